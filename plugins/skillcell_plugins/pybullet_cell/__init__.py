"""The PyBullet emulated cell: a device driver plugin (entry point ``skillcell.drivers: pybullet``).

The only code in skillcell that touches the simulator. It builds the workstation of a cell config
(the Franka Panda from ``pybullet_data``, fixtures and objects from their parts), runs the physics
at the control rate with joint position control, grasps by closing the fingers on an object, and
reports the observed state.
"""

from skillcell_plugins.pybullet_cell.driver import PyBulletCell

__all__ = ["PyBulletCell"]
