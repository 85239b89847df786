"""From a Cartesian reference to the arm: IK (Pinocchio), smoothing (Ruckig), the driver.

- ``driver``: what a device driver provides (and faults an emulated one can inject).
- ``kinematics``: forward and inverse kinematics in the world frame.
- ``perception``: an emulated cell's object poses seen with noise and latency.
- ``motion``: the motion path, Cartesian reference -> IK -> Ruckig -> joint commands.
- ``runner``: a learned skill's references tried on the arm until one is reachable.
- ``trial``: a learned skill run in a cell from a random start, its prerequisites learned too.
"""
