"""Issue 11 sweep: which loss makes the plan head learn early. Usage: sweep.py NAME EPOCHS key=value..."""
import sys, json, time
from training.vae.config import make_config
from training.vae.train import train

if __name__ == "__main__":
    name, epochs = sys.argv[1], int(sys.argv[2])
    ov = {}
    for kv in sys.argv[3:]:
        k, v = kv.split("=", 1)
        ov[k] = json.loads(v) if v[0] in "0123456789-[{tf" else v
    cfg = make_config("cpu", data="runs/cpu/data", epochs=epochs, progress=False, threads=int(__import__("os").environ.get("SWEEP_THREADS", "1")), **ov)
    t = time.time()
    train(cfg, f"runs/exp11/{name}")
    print(name, "done", round(time.time() - t), "s", flush=True)
