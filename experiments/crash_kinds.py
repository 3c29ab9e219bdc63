"""Diagnostic: what kind of crash does a policy have? (validation seeds only)

Runs a policy greedily (speed control; intersection5 with 50 % aggressive drivers unless told) and, at every
collision, records the other vehicle's place and heading in the ego frame (x forward, y left,
metres), both speeds (m/s), whether the other is an aggressive (red-running) driver, and what
the rule driver's obstacle search saw one decision before (red light / vehicle ahead /
crossing traffic). A crash is then classed:

* ``rear-ended`` : the other is behind the ego (x < 0) and heads the same way (|dyaw| < 30°);
* ``ego hits leader`` : the other is ahead (x > 0) and heads the same way;
* ``crossing`` : any other angle (a side or angled impact at a junction).

    python experiments/crash_kinds.py runs/diag/plan90k/seed0/policy.pt \
        --episodes 50 --out runs/diag/crashes_plan90k_s0.csv
    python experiments/crash_kinds.py --privileged runs/diag/priv/seed0/policy.pt ...
"""
from __future__ import annotations

import argparse
import collections
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import sumo_bev  # noqa: E402
from evaluation.policies import load_policy  # noqa: E402
from sumo_bev.csvio import write_csv_atomic  # noqa: E402
from sumo_bev.drivers import RuleDriver  # noqa: E402


def classify(rel_x: float, dyaw: float) -> str:
    if abs(dyaw) < np.radians(30):
        return "rear-ended" if rel_x < 0 else "ego hits leader"
    return "crossing"


def _trail_item(t, other) -> str:
    """One decision before the crash: 'action@ego_speed:(x,y)' of the other vehicle in the ego frame, '-' if absent."""
    pose, speed, a, poses = t
    if other not in poses:
        return f"{a}@{speed:.1f}:-"
    c, s = np.cos(pose[2]), np.sin(pose[2])
    dx, dy = poses[other][0] - pose[0], poses[other][1] - pose[1]
    return f"{a}@{speed:.1f}:({c * dx + s * dy:.1f},{-s * dx + c * dy:.1f})"


def run(policy, seed: int, vehicles: int, aggressive: float) -> dict:
    env = policy._env
    obs, info = env.reset(seed=seed, options={"vehicles": vehicles, "aggressive": aggressive})
    u = env.unwrapped
    policy.reset(seed)
    if hasattr(policy, "attach"):
        policy.attach(u)
    watcher = RuleDriver()
    watcher.attach(u)
    seen, speeds_before, trail = "", {}, []
    while True:
        kinds = sorted({k for _, _, k in watcher.obstacles()})
        seen = "+".join(kinds)
        lv = u.bridge.libsumo.vehicle
        speeds_before = {vid: lv.getSpeed(vid) for vid in u.other_ids}
        ego_speed_before = u.ego.speed
        a = int(policy.act(obs[None])[0])
        trail = (trail + [(u.ego.pose.copy(), u.ego.speed, a, dict(zip(u.other_ids, u.others.poses.copy())))])[-8:]
        obs, r, term, trunc, info = env.step(a)
        if term or trunc:
            break
    ev = info["events"]
    row = {"seed": seed, "crash": int(bool(ev.get("collision"))), "success": int(bool(ev.get("goal_reached"))),
           "red_light": int(info["episode_stats"].get("red_lights", 0) > 0), "time_s": info["time_s"]}
    if row["crash"]:
        other = ev["collided_with"][0]
        ego = u.ego
        try:
            k = list(u.other_ids).index(other)
            ox, oy, oyaw = u.others.poses[k]
        except ValueError:
            ox = oy = oyaw = float("nan")
        c, s = np.cos(ego.yaw), np.sin(ego.yaw)
        dx, dy = ox - ego.x, oy - ego.y
        rel_x, rel_y = c * dx + s * dy, -s * dx + c * dy
        dyaw = float(np.angle(np.exp(1j * (oyaw - ego.yaw))))
        row.update(kind=classify(rel_x, dyaw), rel_x=round(rel_x, 2), rel_y=round(rel_y, 2),
                   dyaw_deg=round(np.degrees(dyaw), 1), ego_speed=round(ego_speed_before, 2),
                   other_speed=round(speeds_before.get(other, float("nan")), 2),
                   other_aggressive=int(other in u.traffic.aggressive_ids), rule_saw=seen or "nothing",
                   ran_red_before=row["red_light"], trail=" ".join(_trail_item(t, other) for t in trail))
    return row


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("policy")
    ap.add_argument("--privileged", action="store_true", help="policy.pt of the privileged diagnostic")
    ap.add_argument("--scenario", default="intersection5")
    ap.add_argument("--aggressive", type=float, default=0.5)
    ap.add_argument("--vehicles", type=int, default=100)
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed-base", type=int, default=1_200_000_000)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    if a.privileged:
        from privileged import PrivilegedPolicy
        pol = PrivilegedPolicy(a.policy)
    else:
        pol = load_policy(a.policy, control="speed")
    pol._env = sumo_bev.make(scenario=a.scenario, vehicles=a.vehicles, aggressive=a.aggressive, control="speed")
    rows = [run(pol, a.seed_base + k, a.vehicles, a.aggressive) for k in range(a.episodes)]
    pol._env.close()
    keys = list(dict.fromkeys(k for r in rows for k in r))
    write_csv_atomic(a.out, keys, [{k: r.get(k, "") for k in keys} for r in rows])
    crashes = [r for r in rows if r["crash"]]
    print(f"{len(rows)} episodes, {len(crashes)} crashes, {sum(r['success'] for r in rows)} successes")
    print("kind:", dict(collections.Counter(r["kind"] for r in crashes)))
    print("other aggressive:", sum(r["other_aggressive"] for r in crashes))
    print("rule saw:", dict(collections.Counter(r["rule_saw"] for r in crashes)))
    for r in crashes:
        print({k: r[k] for k in ("kind", "rel_x", "rel_y", "dyaw_deg", "ego_speed", "other_speed",
                                 "other_aggressive", "rule_saw", "ran_red_before", "trail")})


if __name__ == "__main__":
    main()
