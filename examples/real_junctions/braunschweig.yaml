# written by: python -m sumo_bev.scenario new --net ${SUMO_HOME}/tools/game/bs3d/bs.net.xml --tls fixed --out braunschweig.yaml
name: braunschweig
description: junction cluster_104171179_28142770_28298581_28298587 of bs.net.xml (4 approaches, signalised); ego from 166445405 (straight, left, right)
net:
  net_file: ${SUMO_HOME}/tools/game/bs3d/bs.net.xml
  netconvert_args:
  - --tls.rebuild
  - --tls.default-type
  - static
ego:
  starts:
  - edge: 33049438#1
    pos: 5.0
    jitter: 5.0
  goals:
  - edge: '23204862'
    pos: 100.0
    jitter: 0.0
  - edge: 30425847#1
    pos: 5.0
    jitter: 0.0
  - edge: 23207363#0
    pos: 100.0
    jitter: 0.0
traffic:
  entries:
  - 108892340#1
  - 23209601#2
  - 33049438#0
  - 61734682#1
  exits:
  - '23204862'
  - 23207363#0
  - 29136063#3
  - 30425847#1
episode:
  length_s: 190.0
  warmup_s: 40.0
