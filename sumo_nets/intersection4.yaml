name: intersection4
description: 4-way signalised intersection, 2 lanes per direction, 250 m arms, two-phase plan with permissive left turns (held out for generalisation)
net:
  nodes: intersection4/intersection4.nod.xml
  edges: intersection4/intersection4.edg.xml
  tls: intersection4/intersection4.tll.xml
ego:
  # the ego enters from the north arm and crosses straight to the south arm
  starts:
    - {edge: a1_in, pos: 200.0, jitter: 10.0}
  goals:
    - {edge: a3_out, pos: 40.0, jitter: 5.0}
traffic:
  entries: [a0_in, a1_in, a2_in, a3_in]
  exits: [a0_out, a1_out, a2_out, a3_out]
episode:
  length_s: 90.0
  warmup_s: 40.0
