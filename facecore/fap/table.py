"""The static MPEG-4 FAP table (ISO/IEC 14496-2 Annex C): the 68 facial animation parameters.

Public standard data, written from the facts sheet (``shared/reference/mpeg4_facts.md`` §2.3):
number, name, FAP unit, uni/bidirectional, the direction of motion for positive values, group and
the feature point (FDP ``"group.sub"``) the FAP displaces.

Directions are in the MPEG-4 face (head) frame of DEVELOPERS.md: +x = the face's own LEFT, +y = up,
+z = forward. ``direction_vector(n)`` gives the unit vector of a translational FAP's positive motion
(``None`` for rotations and the high-level FAPs 1-2). A linear FAP value ``v`` moves its FP by
``v * FAPU0 / 1024`` millimetres along that vector; rotation FAPs (23-26, 47-50) are in AU = 1e-5 rad.

This module owns the MPEG-4 facts: the rows, ``N_FAPS``, ``AU_RAD``, ``FAPU_DIVISOR`` and the FAPU0 names
``FAPU_NAMES`` (``FapInfo.unit`` is the unit without the trailing 0). ``facecore.fdt``, ``facecore.fap.clip`` and
``facecore.retarget.rotation`` import them from here; ``facecore.fdt`` adds the FDT's ranges.
"""

from __future__ import annotations

from dataclasses import dataclass

N_FAPS = 68
AU_RAD = 1e-5  # one angle unit in radians
FAPU_DIVISOR = 1024.0  # a linear FAP unit (FAPU) is its neutral distance FAPU0 / FAPU_DIVISOR
FAPU_NAMES = ("IRISD0", "ES0", "ENS0", "MNS0", "MW0")

# Direction words -> head-frame unit vector (x = face's left, y = up, z = forward).
_DIR_VEC = {
    "up": (0.0, 1.0, 0.0),
    "down": (0.0, -1.0, 0.0),
    "left": (1.0, 0.0, 0.0),
    "right": (-1.0, 0.0, 0.0),
    "forward": (0.0, 0.0, 1.0),
}


@dataclass(frozen=True)
class FapInfo:
    number: int  # 1..68
    name: str  # e.g. "open_jaw"
    unit: str  # "IRISD", "ES", "ENS", "MNS", "MW", "AU" or "na" (FAPs 1-2)
    bidirectional: bool  # False for U (values >= 0), True for B
    direction: str  # "up", "down", "left", "right", "forward", "growing", "concave_upward", "na"
    group: int  # 1..10
    fp: str  # feature point "2.1", or "" when the FAP moves no single FP
    rotation: bool  # True for the angle FAPs (unit AU)

    @property
    def fapu0(self) -> str | None:
        """Name of the FAPU0 distance this FAP is measured in (``"MNS0"``), ``None`` for AU/na."""
        return None if self.unit in ("AU", "na") else self.unit + "0"

    @property
    def low_level(self) -> bool:
        return self.number >= 3


# number, name, unit, U/B, +direction, group, FP
_ROWS = [
    (1, "viseme", "na", "na", "na", 1, ""),
    (2, "expression", "na", "na", "na", 1, ""),
    (3, "open_jaw", "MNS", "U", "down", 2, "2.1"),
    (4, "lower_t_midlip", "MNS", "B", "down", 2, "2.2"),
    (5, "raise_b_midlip", "MNS", "B", "up", 2, "2.3"),
    (6, "stretch_l_cornerlip", "MW", "B", "left", 2, "2.4"),
    (7, "stretch_r_cornerlip", "MW", "B", "right", 2, "2.5"),
    (8, "lower_t_lip_lm", "MNS", "B", "down", 2, "2.6"),
    (9, "lower_t_lip_rm", "MNS", "B", "down", 2, "2.7"),
    (10, "raise_b_lip_lm", "MNS", "B", "up", 2, "2.8"),
    (11, "raise_b_lip_rm", "MNS", "B", "up", 2, "2.9"),
    (12, "raise_l_cornerlip", "MNS", "B", "up", 2, "2.4"),
    (13, "raise_r_cornerlip", "MNS", "B", "up", 2, "2.5"),
    (14, "thrust_jaw", "MNS", "U", "forward", 2, "2.1"),
    (15, "shift_jaw", "MW", "B", "right", 2, "2.1"),
    (16, "push_b_lip", "MNS", "B", "forward", 2, "2.3"),
    (17, "push_t_lip", "MNS", "B", "forward", 2, "2.2"),
    (18, "depress_chin", "MNS", "B", "up", 2, "2.10"),
    (19, "close_t_l_eyelid", "IRISD", "B", "down", 3, "3.1"),
    (20, "close_t_r_eyelid", "IRISD", "B", "down", 3, "3.2"),
    (21, "close_b_l_eyelid", "IRISD", "B", "up", 3, "3.3"),
    (22, "close_b_r_eyelid", "IRISD", "B", "up", 3, "3.4"),
    (23, "yaw_l_eyeball", "AU", "B", "left", 3, ""),
    (24, "yaw_r_eyeball", "AU", "B", "left", 3, ""),
    (25, "pitch_l_eyeball", "AU", "B", "down", 3, ""),
    (26, "pitch_r_eyeball", "AU", "B", "down", 3, ""),
    (27, "thrust_l_eyeball", "ES", "B", "forward", 3, ""),
    (28, "thrust_r_eyeball", "ES", "B", "forward", 3, ""),
    (29, "dilate_l_pupil", "IRISD", "B", "growing", 3, "3.5"),
    (30, "dilate_r_pupil", "IRISD", "B", "growing", 3, "3.6"),
    (31, "raise_l_i_eyebrow", "ENS", "B", "up", 4, "4.1"),
    (32, "raise_r_i_eyebrow", "ENS", "B", "up", 4, "4.2"),
    (33, "raise_l_m_eyebrow", "ENS", "B", "up", 4, "4.3"),
    (34, "raise_r_m_eyebrow", "ENS", "B", "up", 4, "4.4"),
    (35, "raise_l_o_eyebrow", "ENS", "B", "up", 4, "4.5"),
    (36, "raise_r_o_eyebrow", "ENS", "B", "up", 4, "4.6"),
    (37, "squeeze_l_eyebrow", "ES", "B", "right", 4, "4.1"),
    (38, "squeeze_r_eyebrow", "ES", "B", "left", 4, "4.2"),
    (39, "puff_l_cheek", "ES", "B", "left", 5, "5.1"),
    (40, "puff_r_cheek", "ES", "B", "right", 5, "5.2"),
    (41, "lift_l_cheek", "ENS", "U", "up", 5, "5.3"),
    (42, "lift_r_cheek", "ENS", "U", "up", 5, "5.4"),
    (43, "shift_tongue_tip", "MW", "B", "right", 6, "6.1"),
    (44, "raise_tongue_tip", "MNS", "B", "up", 6, "6.1"),
    (45, "thrust_tongue_tip", "MW", "B", "forward", 6, "6.1"),
    (46, "raise_tongue", "MNS", "B", "up", 6, "6.2"),
    (47, "tongue_roll", "AU", "U", "concave_upward", 6, "6.3"),
    (48, "head_pitch", "AU", "B", "down", 7, ""),
    (49, "head_yaw", "AU", "B", "left", 7, ""),
    (50, "head_roll", "AU", "B", "right", 7, ""),
    (51, "lower_t_midlip_o", "MNS", "B", "down", 8, "8.1"),
    (52, "raise_b_midlip_o", "MNS", "B", "up", 8, "8.2"),
    (53, "stretch_l_cornerlip_o", "MW", "B", "left", 8, "8.3"),
    (54, "stretch_r_cornerlip_o", "MW", "B", "right", 8, "8.4"),
    (55, "lower_t_lip_lm_o", "MNS", "B", "down", 8, "8.5"),
    (56, "lower_t_lip_rm_o", "MNS", "B", "down", 8, "8.6"),
    (57, "raise_b_lip_lm_o", "MNS", "B", "up", 8, "8.7"),
    (58, "raise_b_lip_rm_o", "MNS", "B", "up", 8, "8.8"),
    (59, "raise_l_cornerlip_o", "MNS", "B", "up", 8, "8.3"),
    (60, "raise_r_cornerlip_o", "MNS", "B", "up", 8, "8.4"),
    (61, "stretch_l_nose", "ENS", "B", "left", 9, "9.1"),
    (62, "stretch_r_nose", "ENS", "B", "right", 9, "9.2"),
    (63, "raise_nose", "ENS", "B", "up", 9, "9.3"),
    (64, "bend_nose", "ENS", "B", "right", 9, "9.3"),
    (65, "raise_l_ear", "ENS", "B", "up", 10, "10.1"),
    (66, "raise_r_ear", "ENS", "B", "up", 10, "10.2"),
    (67, "pull_l_ear", "ENS", "B", "left", 10, "10.3"),
    (68, "pull_r_ear", "ENS", "B", "right", 10, "10.4"),
]

FAPS: tuple[FapInfo, ...] = tuple(
    FapInfo(number=n, name=name, unit=unit, bidirectional=(ub == "B"), direction=d, group=g, fp=fp,
            rotation=(unit == "AU"))
    for n, name, unit, ub, d, g, fp in _ROWS
)
NAMES: tuple[str, ...] = tuple(f.name for f in FAPS)
_BY_NAME = {f.name: f for f in FAPS}

# FAPs 48-50: head rotation (pitch, yaw, roll), AU.
HEAD_ROTATION = (48, 49, 50)
# Pairs (inner FAP, outer FAP) on the same lip location (used to fill one from the other).
INNER_OUTER_LIP = ((4, 51), (5, 52), (6, 53), (7, 54), (8, 55), (9, 56), (10, 57), (11, 58),
                   (12, 59), (13, 60))

assert len(FAPS) == N_FAPS and [f.number for f in FAPS] == list(range(1, N_FAPS + 1))


def info(key: int | str) -> FapInfo:
    """The table row of FAP ``key``: a number 1..68 or a name (``"open_jaw"``). Raises KeyError."""
    if isinstance(key, str):
        k = key.strip().lower()
        if k.isdigit():
            key = int(k)
        elif k in _BY_NAME:
            return _BY_NAME[k]
        else:
            raise KeyError(f"no MPEG-4 FAP named {key!r}")
    if isinstance(key, bool) or not 1 <= int(key) <= N_FAPS:
        raise KeyError(f"FAP numbers are 1..{N_FAPS}, got {key!r}")
    return FAPS[int(key) - 1]


def number(name: str) -> int:
    """FAP number of ``name`` (``"open_jaw"`` -> 3)."""
    return info(name).number


def direction_vector(key: int | str) -> tuple[float, float, float] | None:
    """Head-frame unit vector of a translational FAP's positive motion; ``None`` otherwise."""
    return _DIR_VEC.get(info(key).direction) if not info(key).rotation else None


def unit_mm(key: int | str, fapu0: dict) -> float | None:
    """Millimetres per one FAP unit of FAP ``key`` for the FAPU0 distances ``fapu0`` (mm); None for AU/na."""
    f = info(key)
    return None if f.fapu0 is None else float(fapu0[f.fapu0]) / FAPU_DIVISOR
