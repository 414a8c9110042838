"""Synthetic off-road testbed in MuJoCo: world, UGV, sensors, gymnasium environment, sensor logs.

Importing `sim` registers the gymnasium environment "simimap/UGV-v0" (registration only: nothing is built).
"""

import gymnasium

ENV_ID = "simimap/UGV-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="sim.env:UGVEnv")
