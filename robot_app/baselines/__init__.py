"""The paper's comparison methods: SEDS (Khansari-Zadeh & Billard 2011) and CLF-DM (2014).

Both share the interface of the learning core's ``LyapunovDS``: ``velocity(x)``, ``energy(x)``,
``goal``, ``units``, ``training``, ``certificate``, ``save(path)`` and ``load(path)``.
"""

from robot_app.baselines.clfdm import CLFDM, CLFDMConfig, fit_clfdm
from robot_app.baselines.seds import SEDS, SEDSConfig, fit_seds

__all__ = ["SEDS", "SEDSConfig", "fit_seds", "CLFDM", "CLFDMConfig", "fit_clfdm"]
