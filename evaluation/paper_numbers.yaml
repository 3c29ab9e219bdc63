# The numbers Kargar & Kyrki publish in Tables I-IV (CARLA; 3 runs x 100 episodes, mean and std), read by
# evaluation/paper_numbers.py for the reports' side-by-side tables. Layout: scenario (as sumo-bev names it;
# Table IV's 4-way test is intersection4) -> metric -> method (checked against training.methods.METHODS)
# -> {vehicles: [mean, std]}.

roundabout:
  crash_pct:  # Table I
    dqn_cnn_e2e: {10: [33, 3.5], 50: [48, 4], 100: [50, 3.2]}
    sac_ae: {10: [25, 2.16], 50: [28, 3.3], 100: [31.7, 2.5]}
    curl: {10: [29.4, 1.7], 50: [42, 1.7], 100: [47, 3]}
    dqn_rec: {10: [25, 4.2], 50: [38, 3.8], 100: [41, 4.2]}
    ours: {10: [6, 3.4], 50: [15.6, 4.1], 100: [18.6, 5.4]}
  success_pct:  # Table II
    dqn_cnn_e2e: {10: [59, 4], 50: [49, 3.1], 100: [47, 2.4]}
    sac_ae: {10: [73.7, 1.7], 50: [71, 3], 100: [66.7, 1.7]}
    curl: {10: [60.4, 2.9], 50: [45, 1.7], 100: [48, 3]}
    dqn_rec: {10: [65, 4.4], 50: [54.7, 3.2], 100: [52, 3.6]}
    ours: {10: [91, 3.3], 50: [82.4, 3.5], 100: [79.7, 4.8]}
intersection5:
  crash_pct:  # Table I
    dqn_cnn_e2e: {10: [33.7, 2.5], 50: [39.7, 2.5], 100: [47, 1.7]}
    sac_ae: {10: [27.7, 1.3], 50: [35.7, 0.5], 100: [39.7, 1.3]}
    curl: {10: [25.7, 1.3], 50: [35.4, 1], 100: [41.7, 1.3]}
    dqn_rec: {10: [26.7, 0.5], 50: [33.7, 1.7], 100: [40, 1]}
    ours: {10: [13, 2.2], 50: [20.7, 1.7], 100: [22.4, 2.1]}
  success_pct:  # Table II
    dqn_cnn_e2e: {10: [66.7, 1.3], 50: [59, 2.5], 100: [52.7, 2.1]}
    sac_ae: {10: [70.7, 1.3], 50: [64.7, 1.3], 100: [58.7, 1]}
    curl: {10: [72.3, 1], 50: [63, 0.9], 100: [57.6, 1.7]}
    dqn_rec: {10: [71.3, 1.3], 50: [65.4, 0.5], 100: [59.4, 1.3]}
    ours: {10: [84.7, 3.4], 50: [78, 1.7], 100: [75.7, 3.1]}
  red_light_pct:  # Table III (100 cars only)
    dqn_cnn_e2e: {100: [50, 5]}
    sac_ae: {100: [31.4, 2]}
    curl: {100: [34.4, 1.3]}
    dqn_rec: {100: [38.4, 1.7]}
    ours: {100: [21, 2.5]}
intersection4:
  crash_pct:  # Table IV
    dqn_cnn_e2e: {10: [40, 2.8], 50: [45, 2.8], 100: [55, 2.5]}
    sac_ae: {10: [31, 3.2], 50: [42, 2.1], 100: [53, 3.1]}
    curl: {10: [32, 3.5], 50: [39, 2.2], 100: [51, 2.6]}
    dqn_rec: {10: [30, 2.6], 50: [38, 2.5], 100: [49, 3.9]}
    ours: {10: [20, 2.5], 50: [27, 2.1], 100: [33, 3.6]}
  success_pct:  # Table IV
    dqn_cnn_e2e: {10: [45, 2.3], 50: [40, 3.2], 100: [31, 3.1]}
    sac_ae: {10: [50, 2.8], 50: [42, 2.6], 100: [34, 2.8]}
    curl: {10: [52, 3.2], 50: [43, 2.7], 100: [36, 3.4]}
    dqn_rec: {10: [54, 2.9], 50: [48, 3.2], 100: [45, 3.1]}
    ours: {10: [72, 2.2], 50: [63, 2.1], 100: [56, 2.4]}
  red_light_pct:  # Table IV, passing traffic light (100 cars only)
    dqn_cnn_e2e: {100: [54, 2.5]}
    sac_ae: {100: [38, 3.6]}
    curl: {100: [42, 2.9]}
    dqn_rec: {100: [42, 3.2]}
    ours: {100: [26, 2.3]}
