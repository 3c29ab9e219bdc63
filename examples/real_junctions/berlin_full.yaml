# written by: python -m sumo_bev.scenario new --net ${SUMO_HOME}/tools/game/DRT/osm.net.xml --out berlin_full.yaml
name: berlin_full
description: junction cluster_101333380_1652675105_1704693841_2169462573_3366619456_3366620150_3366620151_3366620152_3366620154_3366620155_3366620157_3646631965_5226716099_5226720613_5226721573 of osm.net.xml (4 approaches, signalised); ego from 414563781 (straight, left, right)
net:
  net_file: ${SUMO_HOME}/tools/game/DRT/osm.net.xml
ego:
  starts:
  - edge: 40191606#0
    pos: 33.0
    jitter: 5.0
  goals:
  - edge: 40191607#1
    pos: 100.0
    jitter: 0.0
  - edge: '541676219'
    pos: 51.0
    jitter: 0.0
  - edge: 24152326#0
    pos: 8.7
    jitter: 0.0
traffic:
  entries:
  - '-152839428'
  - 143308549#1
  - '153021549'
  - '318210356'
  exits:
  - 24152326#0
  - 318210389#0
  - 40191607#1
  - 461514282#0
episode:
  length_s: 190.0
  warmup_s: 40.0
