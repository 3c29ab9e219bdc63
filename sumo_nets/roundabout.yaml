name: roundabout
description: two-lane roundabout (radius 32 m), four 250 m two-lane arms, no signals
net:
  nodes: roundabout/roundabout.nod.xml
  edges: roundabout/roundabout.edg.xml
ego:
  # the ego enters from the east arm and leaves by the west arm (half way round)
  starts:
    - {edge: a0_in, pos: 200.0, jitter: 10.0}
  goals:
    - {edge: a2_out, pos: 40.0, jitter: 5.0}
traffic:
  entries: [a0_in, a1_in, a2_in, a3_in]
  exits: [a0_out, a1_out, a2_out, a3_out]
episode:
  length_s: 100.0
  warmup_s: 40.0
