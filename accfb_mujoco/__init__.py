"""accfb-mujoco: acceleration feedback via algebraic state estimation, in MuJoCo and Rerun.

A reproduction of Delpoux, Sira-Ramirez and Floquet, "Acceleration Feedback via an algebraic
state estimation method" (IEEE CDC 2013). The numerics (:mod:`.equations`, :mod:`.estimator`,
:mod:`.controller`, :mod:`.reference`, :mod:`.noise`) import numpy only; MuJoCo lives in
:mod:`.plant` and :mod:`.loop`, Rerun in :mod:`.recording`.
"""

__version__ = "0.1.0"
