"""Export trained agents into a self-contained folder (the repository's ``models/``).

    python -m training.export runs/cpu/rl/intersection5/ours/seed0 --out models

copies, per run directory, ``policy.pt`` (its encoder path rewritten to the exported VAE,
relative to the folder that holds ``--out``), ``config.yaml``, ``summary.json`` and
``episodes.csv`` to ``OUT/<scenario>/<method>/<run name>/``, and the VAE it was trained with
(``vae.pt``, ``config.yaml``, ``summary.json``) once to ``OUT/vae/<heads>/``, or to
``OUT/vae/<heads>-<first 8 hex digits of its SHA-256>/`` when ``OUT/vae/<heads>/`` already holds
another VAE with these heads (policies exported before keep theirs).
``evaluation.evaluate --policy models/intersection5/ours/seed0/policy.pt`` then works from a
fresh clone: the relative encoder path is resolved above the policy file. A pixel method's policy
(``dqn_cnn_e2e``, ``sac_ae``, ``curl`` and their continuous variants) holds its own encoder and is
copied as it is. A run whose snapshots were chosen on validation seeds (``evaluation.select``:
``policy_selected.pt``, ``selection.json``) exports the chosen policy, the one the tables evaluate,
as ``policy.pt``, with ``selection.json`` beside it. Files are written atomically; running it again
overwrites the same files.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

from sumo_bev.atomic import copy_verified, torch_load, torch_save, verify, write_text


def _copy(src: Path, dst: Path):
    if src.is_file():
        write_text(dst, src.read_text())


def export_run(run: Path, out: Path) -> dict:
    """Export one run directory; returns {'policy': path, 'vae': path or None (a pixel method), 'selected': whether
    the policy is the one chosen on validation seeds}."""
    from training.methods import get as get_method
    from training.policy_file import read_policy_file

    run, out = Path(run), Path(out)
    selected = (run / "policy_selected.pt").is_file() and (run / "selection.json").is_file()
    pol_path = run / ("policy_selected.pt" if selected else "policy.pt")
    meta = read_policy_file(pol_path)  # clear errors for a missing or unfinished run
    cfg = meta["config"]
    method, scenario = meta["method"], Path(str(cfg.get("scenario", "scenario"))).stem
    dst = out / scenario / method / run.name
    ck = torch_load(pol_path, "policy checkpoint")
    ck["exported_from"] = str(pol_path)
    # a frozen-VAE policy names its exported VAE; a pixel method's encoder is in the policy itself
    vae = _export_vae(meta, pol_path, out) if get_method(method).representation.kind == "frozen_vae" else None
    if vae is not None:
        ck["encoder"] = vae.as_posix()  # relative to the folder holding OUT (found above the policy)
    torch_save(ck, dst / "policy.pt", "policy file")
    for name in ("config.yaml", "summary.json", "episodes.csv") + (("selection.json",) if selected else ()):
        _copy(run / name, dst / name)
    return {"policy": str(dst / "policy.pt"), "vae": None if vae is None else str(vae), "selected": selected}


def _export_vae(meta: dict, pol_path: Path, out: Path) -> Path:
    """Copy the VAE a frozen-VAE policy reads to OUT/vae/<heads>[-<hash>]/ (once); returns its vae.pt path."""
    from training.methods import get as get_method
    from training.policy_file import find_encoder
    from training.representations import heads_name

    heads = heads_name(get_method(meta["method"]).representation.heads)
    enc = find_encoder(Path(meta["encoder"]), pol_path)
    if not enc.is_file():
        raise FileNotFoundError(f"{pol_path}: its encoder {meta['encoder']} is not there")
    vae_dir = out / "vae" / heads
    data = verify(enc, "VAE checkpoint")  # checked against its sidecar before it is copied
    if (vae_dir / "vae.pt").is_file() and (vae_dir / "vae.pt").read_bytes() != data:
        vae_dir = out / "vae" / f"{heads}-{hashlib.sha256(data).hexdigest()[:8]}"
    if not (vae_dir / "vae.pt").is_file():
        copy_verified(enc, vae_dir / "vae.pt", "VAE checkpoint")  # with its sidecar vae.pt.sha256
    for name in ("config.yaml", "summary.json"):
        _copy(enc.parent / name, vae_dir / name)
    return vae_dir / "vae.pt"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.export", description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="run directories of training.train (each with policy.pt)")
    ap.add_argument("--out", default="models", help="export folder (default models)")
    a = ap.parse_args(argv)
    try:
        done = [export_run(Path(r), Path(a.out)) for r in a.runs]
    except (ValueError, OSError) as e:  # OSError: FileNotFoundError, OutputError
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(done, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
