"""SimiMapPose localization stack: LIO, BEV, road similarity, NCC particle filter, path matching, metrics.

Runs on recorded or real logs without the simulator. Importing it stays light (no torch, no MuJoCo).
"""

__version__ = "0.1.0"
