"""Every MJCF name of the UGV (ugv.xml) and of the scene around it (sim/world/build*.py), in one place.

Code refers to model elements through these constants, never through string literals, so that renaming an
element in the MJCF is a one-line change here (the mujoco_menagerie / dm_control convention).
"""

from __future__ import annotations

from pathlib import Path

UGV_XML = Path(__file__).resolve().parent / "ugv.xml"

# Bodies and joints of the vehicle.
BASE_BODY = "base"  # the free body; its frame is the vehicle base frame (x forward, y left, z up, origin on
# the ground plane below the chassis centre at nominal ride height)
FREE_JOINT = "base_free"
WHEELS = ("fl", "fr", "rl", "rr")  # front-left, front-right, rear-left, rear-right
FRONT_WHEELS = ("fl", "fr")


def suspension_joint(wheel: str) -> str:
    return f"susp_{wheel}"


def steer_joint(wheel: str) -> str:
    return f"steer_{wheel}"


def wheel_joint(wheel: str) -> str:
    return f"spin_{wheel}"


def wheel_geom(wheel: str) -> str:
    return f"tyre_{wheel}"


def drive_actuator(wheel: str) -> str:
    return f"drive_{wheel}"


def steer_actuator(wheel: str) -> str:
    return f"steer_{wheel}"


CHASSIS_GEOM = "chassis"

# Sensor sites (their poses in the base frame are the rig's calibration).
LIDAR_SITE = "lidar"
IMU_SITE = "imu"
GNSS_SITE = "gnss_antenna"

# Cameras: 3 visible-light + 3 infrared, front / left / right (sensors.camera.yaw_offsets_deg order).
CAMERA_SIDES = ("front", "left", "right")
RGB_CAMERAS = tuple(f"rgb_{s}" for s in CAMERA_SIDES)
IR_CAMERAS = tuple(f"ir_{s}" for s in CAMERA_SIDES)
CAMERAS = RGB_CAMERAS + IR_CAMERAS

# Lights on the vehicle, switched on at night.
HEADLIGHTS = ("headlight_left", "headlight_right", "worklight_left", "worklight_right")

# Scene elements added by sim/world/build*.py.
SUN_LIGHT = "sun"
TERRAIN_HFIELD = "terrain"  # the physics height field asset
TERRAIN_BODY = "terrain_body"  # mocap body carrying the (re-centred) physics height field
TERRAIN_GEOM = "terrain"
TILE_PREFIX = "tile_"  # render-only terrain mesh slots, each holding one streamed tile: tile_<k>, tile_<k>_far
OBJECT_PREFIX = "obj_"  # trees, bushes, rocks: obj_<k>_trunk, obj_<k>_crown

# Geom groups (mjvOption.geomgroup): what each render shows.
GROUP_VEHICLE = 0
GROUP_VISIBLE = 1  # tiles and objects currently drawn (chosen per camera by the scene's culling)
GROUP_PHYSICS_ONLY = 3  # the height field: collides, never drawn
GROUP_HIDDEN = 4  # tiles and objects out of view
