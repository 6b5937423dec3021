"""Cross-embodiment transfer by propose-filter-generate (docs/transfer.md): the candidate
filter against a target robot's reachability map, and the one conversion between the hand and
grip-site frames."""

from ..geometry import HAND_TO_SITE, keyposes_to_site_poses, r6d_hand_to_site
from .filter import FilterResult, filter_candidates, select_candidates

__all__ = [
    "HAND_TO_SITE",
    "FilterResult",
    "filter_candidates",
    "keyposes_to_site_poses",
    "r6d_hand_to_site",
    "select_candidates",
]
