"""Insertion modes and presets of the scripted experts (kept free of heavy imports for the
command line)."""

import math

#: Insertion modes of the Square nut: the world heading (radians) of the handle once the nut is
#: on the peg. The robot stands at -x looking along +x, so "left" is +y.
SQUARE_MODES = {
    0: ("handle_front", math.pi),  # handle pointing back at the robot (-x)
    1: ("handle_left", 0.5 * math.pi),  # handle pointing to the robot's left (+y)
    2: ("handle_right", -0.5 * math.pi),  # handle pointing to the robot's right (-y)
}
#: Default probabilities of the three insertion modes.
SQUARE_MODE_PROBS = (0.5, 0.25, 0.25)

#: How the Square expert picks the side of the handle to grasp (ExpertConfig.grasp_side).
GRASP_SIDES = ("mode", "pose")
#: The experts' presets, named after robomimic's datasets (docs/demos.md). ``mh``: the hesitant,
#: slow expert of the earlier datasets (pauses, crawling approaches, a grasp side that follows the
#: insertion mode), harder like robomimic's multi-human sets. ``ph``: a proficient operator whose
#: demos match the statistics of robomimic's proficient-human sets: no hesitation, brisk moves and
#: approaches, short waits, one grasp side per nut pose.
EXPERT_PRESETS = {
    "mh": {},
    "ph": {
        "hesitation_prob": 0.0,
        "align_pause_prob": 0.0,
        "pause_scale": 0.5,
        "grip_wait_scale": 0.7,
        "tempo": (0.5, 0.62),
        "approach_speed": (0.06, 0.09),
        "grasp_side": "pose",
        "gentle_turns": True,
    },
}
