"""The numbers Kargar & Kyrki publish in Tables I-IV (CARLA; 3 runs x 100 episodes, mean ± std), for side-by-side reports.

``TABLES[(scenario, metric)][method][vehicles] = (mean, std)`` with scenario as sumo-bev names it
(``roundabout``, ``intersection5``; Table IV's 4-way test is ``intersection4``) and metric one of
``crash_pct``, ``success_pct``, ``red_light_pct`` (Table III and Table IV's "passing traffic light":
100 cars only).
"""
from __future__ import annotations

_M = ("dqn_cnn_e2e", "sac_ae", "curl", "dqn_rec", "ours")
_V = (10, 50, 100)


def _rows(*rows):
    return {m: dict(zip(_V, r)) for m, r in zip(_M, rows)}


TABLES: dict = {
    ("roundabout", "crash_pct"): _rows(((33, 3.5), (48, 4), (50, 3.2)), ((25, 2.16), (28, 3.3), (31.7, 2.5)),
                                       ((29.4, 1.7), (42, 1.7), (47, 3)), ((25, 4.2), (38, 3.8), (41, 4.2)),
                                       ((6, 3.4), (15.6, 4.1), (18.6, 5.4))),
    ("intersection5", "crash_pct"): _rows(((33.7, 2.5), (39.7, 2.5), (47, 1.7)), ((27.7, 1.3), (35.7, 0.5), (39.7, 1.3)),
                                          ((25.7, 1.3), (35.4, 1), (41.7, 1.3)), ((26.7, 0.5), (33.7, 1.7), (40, 1)),
                                          ((13, 2.2), (20.7, 1.7), (22.4, 2.1))),
    ("roundabout", "success_pct"): _rows(((59, 4), (49, 3.1), (47, 2.4)), ((73.7, 1.7), (71, 3), (66.7, 1.7)),
                                         ((60.4, 2.9), (45, 1.7), (48, 3)), ((65, 4.4), (54.7, 3.2), (52, 3.6)),
                                         ((91, 3.3), (82.4, 3.5), (79.7, 4.8))),
    ("intersection5", "success_pct"): _rows(((66.7, 1.3), (59, 2.5), (52.7, 2.1)), ((70.7, 1.3), (64.7, 1.3), (58.7, 1)),
                                            ((72.3, 1), (63, 0.9), (57.6, 1.7)), ((71.3, 1.3), (65.4, 0.5), (59.4, 1.3)),
                                            ((84.7, 3.4), (78, 1.7), (75.7, 3.1))),
    ("intersection5", "red_light_pct"): {m: {100: v} for m, v in zip(_M, ((50, 5), (31.4, 2), (34.4, 1.3), (38.4, 1.7),
                                                                          (21, 2.5)))},
    ("intersection4", "crash_pct"): _rows(((40, 2.8), (45, 2.8), (55, 2.5)), ((31, 3.2), (42, 2.1), (53, 3.1)),
                                          ((32, 3.5), (39, 2.2), (51, 2.6)), ((30, 2.6), (38, 2.5), (49, 3.9)),
                                          ((20, 2.5), (27, 2.1), (33, 3.6))),
    ("intersection4", "success_pct"): _rows(((45, 2.3), (40, 3.2), (31, 3.1)), ((50, 2.8), (42, 2.6), (34, 2.8)),
                                            ((52, 3.2), (43, 2.7), (36, 3.4)), ((54, 2.9), (48, 3.2), (45, 3.1)),
                                            ((72, 2.2), (63, 2.1), (56, 2.4))),
    ("intersection4", "red_light_pct"): {m: {100: v} for m, v in zip(_M, ((54, 2.5), (38, 3.6), (42, 2.9), (42, 3.2),
                                                                          (26, 2.3)))},
}
