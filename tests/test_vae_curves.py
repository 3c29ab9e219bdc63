"""evaluation.vae_curves: per-head curves and the 'first epoch reaching a target' table from val.csv files."""
from __future__ import annotations

import csv

from evaluation.vae_curves import main


def write_val(path, plan_iou, pred_iou):
    path.mkdir(parents=True)
    with open(path / "val.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["epoch", "step", "loss", "rec", "plan", "pred", "kl", "plan_iou", "pred_iou", "active_units"])
        for e, (a, b) in enumerate(zip(plan_iou, pred_iou)):
            w.writerow([e, 10 * (e + 1), 100.0, 50.0, 30.0 - e, 20.0 - e, 5.0, a, b, 20])


def test_table_plot_and_csv(tmp_path, capsys):
    write_val(tmp_path / "a0", [0.5, 0.81, 0.85], [0.5, 0.6, 0.72])
    write_val(tmp_path / "a1", [0.7, 0.79, 0.80], [0.5, 0.6, 0.65])
    write_val(tmp_path / "b0", [0.0, 0.0], [0.4, 0.5])
    out = tmp_path / "out"
    assert main(["--group", f"new={tmp_path / 'a0'},{tmp_path / 'a1'}", "--group", f"old={tmp_path / 'b0'}",
                 "--out", str(out), "--epochs", "2,3"]) == 0
    md = (out / "vae_heads.md").read_text().splitlines()
    new = next(r for r in md if r.startswith("| new "))
    assert "| 2 | 0.800 ± 0.010 | 0.600 ± 0.000 | 0.825 ± 0.025 | 0.685 ± 0.035 | 2, 3 | 3, never |" in new
    old = next(r for r in md if r.startswith("| old "))
    assert "| – | – | never | never |" in old                       # epoch 3 missing for a 2-epoch run
    assert (out / "vae_heads.png").stat().st_size > 10_000
    with open(out / "vae_heads.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 8 and {r["group"] for r in rows} == {"new", "old"}
    assert main(["--group", "broken", "--out", str(out)]) == 2
    assert "expected NAME=RUN" in capsys.readouterr().err
    assert main(["--group", f"x={tmp_path / 'nope'}", "--out", str(out)]) == 2
