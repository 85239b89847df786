"""The paper's figures (Guo and Bürger, Sec. VI; shared BENCHMARK.md), beside which the benchmark
puts ours: the GTN's per task (Table I) and what Sec. VI-C says of the four baselines."""

from __future__ import annotations

PAPER = {   # Table I: Xi, t_D [h], |G|, t_L [s], t_V [s], t_E [s], success
    "scrabble-task1": (100, 7.3, (12, 20, 28), 2.8, 5.8, 0.7, 1.00),
    "scrabble-task2": (150, 18.1, (15, 27, 32), 7.8, 8.9, 0.8, 0.96),
    "scrabble-task3": (500, 101, (29, 53, 256), 245, 19.5, 1.5, 0.95),
    "assembly": (80, 2.5, (12, 19, 27), 1.3, 3.8, 0.3, 1.00),
}

# Table "learning time" (s): MLP, NPI per task; its GTN column repeats Table I's TP-GMM counts
# (28, 32, 256, 27), so the GTN's learning time is Table I's t_L
LEARNING_S = {
    "scrabble-task1": {"mlp": 53, "npi": 182},
    "scrabble-task2": {"mlp": 70, "npi": 250},
    "scrabble-task3": {"mlp": 120, "npi": 582},
    "assembly": {"mlp": 57, "npi": 84},
}
POLICY_SUCCESS = 0.30     # MLP and NPI: "around 30 % for all tasks"
POLICY_DECISION_S = 0.1   # MLP and NPI: "a direct evaluation of the policy takes around 0.1 s"
HB_MP_QUERY_S = 7.0       # Hb-mp: "around 7 s per query"; Hb-lfd "10-times faster"
SEARCH_RATIO = 100        # the search planners' solution time: "a 100-fold" the GTN's
