"""Planning over learned skills (paper Sec. IV-V): the task's problems, and (to come) the hybrid
search, plan datasets and the GTN.

- ``problems``: random initial and goal states from a cell config, and the goal test.
"""
