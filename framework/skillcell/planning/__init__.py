"""Planning over learned skills (paper Sec. IV-V). Nothing here names a task, skill or object.

- ``problems``: random initial and goal states from a cell config, and the goal test.
- ``reach``: whether a drawn goal is within the reach of the demonstration scripts.
- ``planner``: the contract of planner plugins, one ``Protocol`` per role.
- ``search``: the hybrid search over the skills' effect models (Hb-lfd, Sec. V-A-2).
- ``dataset``: the plan dataset Xi, generated over processes.
- ``gtn``: GTN learning (Alg. 1) and queries with failure detection and recovery (Alg. 2).
- ``explain``: decision records made readable (Sec. V-B-4).
- ``online``: decide, execute on the arm, observe, until the goal or an unrecoverable state.
- ``benchmark``: a task end to end, reported beside the paper.
- ``summary``: the tasks run in turn and combined: one report, one table, PNG figures.
"""
