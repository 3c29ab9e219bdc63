"""Which VAE loss makes the plan head learn early (issue 11's sweep): one CPU-profile VAE run per call.

    python experiments/vae_loss_sweep.py NAME EPOCHS [key=value ...]    # writes runs/exp11/NAME

key=value pairs are VAEConfig fields (values read as JSON when they look like numbers, lists, objects or booleans);
SWEEP_THREADS sets torch's threads (default 1).
"""
import argparse
import json
import os
import time

from training.vae.config import make_config
from training.vae.train import train


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("name", help="run name: the run goes to runs/exp11/NAME")
    ap.add_argument("epochs", type=int)
    ap.add_argument("overrides", nargs="*", metavar="key=value", help="VAEConfig fields")
    ap.add_argument("--data", default="runs/cpu/data")
    a = ap.parse_args(argv)
    ov = {}
    for kv in a.overrides:
        k, v = kv.split("=", 1)
        ov[k] = json.loads(v) if v[0] in "0123456789-[{tf" else v
    cfg = make_config("cpu", data=a.data, epochs=a.epochs, progress=False,
                      threads=int(os.environ.get("SWEEP_THREADS", "1")), **ov)
    t = time.time()
    train(cfg, f"runs/exp11/{a.name}")
    print(a.name, "done", round(time.time() - t), "s", flush=True)


if __name__ == "__main__":
    main()
