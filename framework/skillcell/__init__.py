"""skillcell: a plugin-based skill framework that learns skill coordination (Geometric Task Networks).

The import package lives in ``framework/skillcell/``; ``skillcell.models`` holds the probabilistic
models (TP-GMM, TP-HSMM, LQT, GMR) everything else is built on.
"""

from skillcell.errors import SkillcellError

__version__ = "0.1.0"
__all__ = ["SkillcellError", "__version__"]
