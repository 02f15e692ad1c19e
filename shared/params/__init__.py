"""Parameters as frozen dataclasses, loaded from TOML profiles with strict validation.

A profile file is `configs/profiles/<name>.toml`. It may start with `extends = "<other>"`
to inherit another profile and override some keys (tables merge, arrays replace). Every
key is checked: an unknown key, a missing required one, a wrong type, a wrong length or a
value out of range raises ConfigError naming the key (`controller.spring_snap.fmax`).

One concept per module: `loader` (build, ConfigError, read_toml), `controller`, `gripper`,
`replan`, `simbot`, `profile` (Profile, load_profile, apply_overrides) and `cli`
(parse_override, --profile and --set). Import from `shared.params`.
"""

from shared.params.cli import add_profile_arguments, parse_override, profile_from_args
from shared.params.controller import (
    HAND_REPULSOR_JOINTS,
    ControllerParams,
    DamperParams,
    FunnelParams,
    HandRepulsorParams,
    JointDampingParams,
    JointLimitParams,
    JointSpeedParams,
    NearHandParams,
    PostureParams,
    RepulsorParams,
    SaturatedSpringParams,
)
from shared.params.gripper import GripperModuleParams
from shared.params.loader import CONFIG_DIR, ConfigError, build, read_toml
from shared.params.profile import (
    PROFILE_DIR,
    Profile,
    apply_overrides,
    load_profile,
    profile_data,
    profile_provenance,
)
from shared.params.replan import ReplanParams
from shared.params.simbot import SimbotParams, load_simbot_params

__all__ = [
    "CONFIG_DIR",
    "HAND_REPULSOR_JOINTS",
    "PROFILE_DIR",
    "ConfigError",
    "ControllerParams",
    "DamperParams",
    "FunnelParams",
    "GripperModuleParams",
    "HandRepulsorParams",
    "JointDampingParams",
    "JointLimitParams",
    "JointSpeedParams",
    "NearHandParams",
    "PostureParams",
    "Profile",
    "ReplanParams",
    "RepulsorParams",
    "SaturatedSpringParams",
    "SimbotParams",
    "add_profile_arguments",
    "apply_overrides",
    "build",
    "load_profile",
    "load_simbot_params",
    "parse_override",
    "profile_data",
    "profile_from_args",
    "profile_provenance",
    "read_toml",
]
