name: intersection5
description: 5-way signalised intersection, irregular arm angles, 2 lanes per direction, 250 m arms, one protected phase per approach
net:
  nodes: intersection5/intersection5.nod.xml
  edges: intersection5/intersection5.edg.xml
  tls: intersection5/intersection5.tll.xml
ego:
  # the ego enters from the north arm and crosses straight to the south-west arm
  starts:
    - {edge: a0_in, pos: 200.0, jitter: 10.0}
  goals:
    - {edge: a2_out, pos: 40.0, jitter: 5.0}
traffic:
  entries: [a0_in, a1_in, a2_in, a3_in, a4_in]
  exits: [a0_out, a1_out, a2_out, a3_out, a4_out]
episode:
  length_s: 150.0
  warmup_s: 40.0
