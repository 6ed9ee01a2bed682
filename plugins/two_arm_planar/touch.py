"""Touch sensors and the somatotopic surface of the two-arm body (DESIGN §3).

The reachable surface is walked as seven unit-long sides (arc position s ∈ [0, 7]):
0 outer AB (B→A), 1 inner AB (A→B), 2 inner BC (B→C), 3 front CD (C→D), 4 inner DE
(D→E), 5 inner EF (E→F), 6 outer EF (F→E). "Inner" is the left of the chain direction
(A→B→C→D→E→F), which faces the body's front and midline. m sensors per side (the
body's ``sensors_per_side``; 8 by default, DESIGN's 56 sensors) sit at s = j + (k + 0.5)/m,
each a half-disc of radius r on its side of its segment; sensor j·m + k is the k-th of
side j. Each cell's sensors are kept as a bit mask in ``ceil(7m / 64)`` uint64 words
(:func:`sensor_words`): bit k % 64 of word k // 64 is sensor k.

Numba scalar kernels (``arc_frame``, ``touches_point``, ``arm_ik``) serve the planners;
the numpy functions below them serve tasks and scoring.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from callosum.plugins.two_arm_planar.kernels import forward_point_array

N_SIDES = 7
PER_SIDE = 8  # DESIGN §3's sensors per side, the default of the body's ``sensors_per_side``
N_SENSORS = N_SIDES * PER_SIDE  # 56 at the default density
WORD_BITS = 64
ARC_LENGTH = float(N_SIDES)
A, F = 0, 5
# side j: (walk from, walk to, chain-direction from, chain-direction to, inner?)
SIDES = np.array(
    [
        [1, 0, 0, 1, 0],
        [0, 1, 0, 1, 1],
        [1, 2, 1, 2, 1],
        [2, 3, 2, 3, 1],
        [3, 4, 3, 4, 1],
        [4, 5, 4, 5, 1],
        [5, 4, 4, 5, 0],
    ],
    dtype=np.int64,
)
# Contact hand per side: targets on the left arm (0-2) are touched by the right hand F,
# targets on the right arm (4-6) by the left hand A, the body segment (3) by either.
CONTACT = np.array([[F, F], [F, F], [F, F], [A, F], [A, A], [A, A], [A, A]], dtype=np.int64)


@nb.njit(cache=True, inline="always")
def arc_frame(pts, s, out):
    """Point on the surface at arc position s and its outward unit normal: out = (x, y, nx, ny)."""
    j = min(int(math.floor(s)), N_SIDES - 1)
    j = max(j, 0)
    f = s - j
    p, q, c0, c1, inner = SIDES[j, 0], SIDES[j, 1], SIDES[j, 2], SIDES[j, 3], SIDES[j, 4]
    out[0] = pts[p, 0] + f * (pts[q, 0] - pts[p, 0])
    out[1] = pts[p, 1] + f * (pts[q, 1] - pts[p, 1])
    dx = pts[c1, 0] - pts[c0, 0]
    dy = pts[c1, 1] - pts[c0, 1]
    norm = math.sqrt(dx * dx + dy * dy)
    sign = 1.0 if inner == 1 else -1.0  # left normal of the chain direction is (-dy, dx)
    out[2] = -sign * dy / norm
    out[3] = sign * dx / norm
    return j


@nb.njit(cache=True, inline="always")
def nearest_sensor_index(s, per_side=PER_SIDE):
    """Sensor nearest along the surface to arc position s (scalar twin of nearest_sensor)."""
    s = min(max(s, 0.0), ARC_LENGTH)
    j = min(int(math.floor(s)), N_SIDES - 1)
    k = min(max(int(math.floor((s - j) * per_side)), 0), per_side - 1)
    return j * per_side + k


@nb.njit(cache=True, inline="always")
def sensor_arc(k, per_side):
    """Arc position of sensor k's centre (scalar twin of sensor_arcs)."""
    return k // per_side + (k % per_side + 0.5) / per_side


def sensor_words(n_sensors: int) -> int:
    """uint64 words of a per-cell sensor mask: ceil(n_sensors / 64)."""
    return -(-n_sensors // WORD_BITS)


@nb.njit(cache=True, inline="always")
def touches_point(pts, s, radius, frame):
    """Index of the hand tip (A or F) inside the half-disc at arc position s, or -1.

    Collision is not checked here: a touching posture must also be collision-free.
    """
    j = arc_frame(pts, s, frame)
    for h in range(2):
        tip = CONTACT[j, h]
        dx = pts[tip, 0] - frame[0]
        dy = pts[tip, 1] - frame[1]
        if dx * dx + dy * dy <= radius * radius and dx * frame[2] + dy * frame[3] >= 0.0:
            return tip
    return -1


@nb.njit(cache=True, inline="always")
def arm_ik(tx, ty, length, lo, hi, out):
    """Left-arm joint angles (θ1, θ2) putting tip A at (tx, ty); False if unreachable.

    With equal segments the elbow's interior angle follows from the law of cosines and
    is unique in [0°, 180°]; the shoulder then sits (180° − θ2)/2 beyond the target's
    bearing. The right arm uses the mirror image (x → length − x).
    """
    d2 = tx * tx + ty * ty
    c = 1.0 - d2 / (2.0 * length * length)
    if c < -1.0 - 1e-12 or c > 1.0:
        return False
    c = min(1.0, max(-1.0, c))
    t2 = math.degrees(math.acos(c))
    t1 = math.degrees(math.atan2(ty, tx)) + (180.0 - t2) / 2.0
    out[0] = t1
    out[1] = t2
    return lo <= t1 <= hi and lo <= t2 <= hi


def sensor_arcs(per_side: int = PER_SIDE) -> np.ndarray:
    """Arc positions of the 7·per_side sensor centres, in sensor-index order (side-major)."""
    j, k = np.divmod(np.arange(N_SIDES * per_side), per_side)
    return j + (k + 0.5) / per_side


SEGMENT_NAMES = ("AB", "AB", "BC", "CD", "DE", "EF", "EF")


def sensor_table(points: np.ndarray, per_side: int = PER_SIDE) -> dict[str, np.ndarray]:
    """All 7·per_side sensors of one posture (chain points (6, 2)): segment, side, arc, centre, normal."""
    arcs = sensor_arcs(per_side)
    side = np.arange(len(arcs)) // per_side
    centre, normal = surface_frame(np.broadcast_to(points, (len(arcs), 6, 2)), arcs)
    return {
        "segment": np.array(SEGMENT_NAMES)[side],
        "side": np.where(SIDES[side, 4] == 1, "inner", "outer"),
        "arc": arcs,
        "centre": centre,
        "normal": normal,
    }


def nearest_sensor(s: np.ndarray, per_side: int = PER_SIDE) -> np.ndarray:
    """The sensor whose centre is nearest along the surface to each arc position."""
    s = np.clip(np.asarray(s, dtype=float), 0.0, ARC_LENGTH)
    j = np.minimum(np.floor(s), N_SIDES - 1).astype(np.int64)
    k = np.clip(np.floor((s - j) * per_side), 0, per_side - 1).astype(np.int64)
    return j * per_side + k


def surface_frame(points: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Surface point (..., 2) and outward normal (..., 2) at arc positions s (...,).

    ``points`` (..., 6, 2) are the chain points of the postures the targets ride on.
    """
    s = np.asarray(s, dtype=float)
    j = np.clip(np.floor(s), 0, N_SIDES - 1).astype(np.int64)
    f = (s - j)[..., None]
    side = SIDES[j]
    take = lambda idx: np.take_along_axis(points, idx[..., None, None].repeat(2, -1), -2)[..., 0, :]
    p, q = take(side[..., 0]), take(side[..., 1])
    c0, c1 = take(side[..., 2]), take(side[..., 3])
    d = c1 - c0
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    sign = np.where(side[..., 4] == 1, 1.0, -1.0)[..., None]
    normal = sign * np.stack([-d[..., 1], d[..., 0]], -1)
    return p + f * (q - p), normal


def touching_tip(points: np.ndarray, s: np.ndarray, radius: float) -> np.ndarray:
    """Which hand tip (A=0 or F=5) is inside the half-disc at s, or -1 (vectorised)."""
    centre, normal = surface_frame(points, s)
    j = np.clip(np.floor(np.asarray(s, dtype=float)), 0, N_SIDES - 1).astype(np.int64)
    result = np.full(np.shape(s), -1, dtype=np.int64)
    for h in (1, 0):  # earlier hand wins, as in the kernel
        tip = CONTACT[j, h]
        d = np.take_along_axis(points, tip[..., None, None].repeat(2, -1), -2)[..., 0, :] - centre
        inside = (np.sum(d * d, -1) <= radius**2) & (np.sum(d * normal, -1) >= 0.0)
        result = np.where(inside, tip, result)
    return result


@nb.njit(cache=True, parallel=True)
def touch_grid(centres, labels, length, radius, per_side):
    """Bit k % 64 of word k // 64 of cell c is set when c's centre posture touches sensor k
    (collision-free); (cells, ceil(7·per_side / 64)) uint64."""
    r = centres.shape[0]
    cells = r**4
    flat = labels.reshape(cells)
    n_sensors = N_SIDES * per_side
    arcs = np.empty(n_sensors)
    for k in range(n_sensors):
        arcs[k] = sensor_arc(k, per_side)
    words = (n_sensors + WORD_BITS - 1) // WORD_BITS
    out = np.zeros((cells, words), dtype=np.uint64)
    for c in nb.prange(cells):
        if flat[c] == 2:  # colliding postures touch nothing
            continue
        pts = np.empty((6, 2))
        frame = np.empty(4)
        forward_point_array(
            centres[c // (r * r * r)], centres[(c // (r * r)) % r], centres[(c // r) % r], centres[c % r], length, pts
        )
        for w in range(words):
            bits = np.uint64(0)
            for b in range(min(WORD_BITS, n_sensors - w * WORD_BITS)):
                if touches_point(pts, arcs[w * WORD_BITS + b], radius, frame) >= 0:
                    bits |= np.uint64(1) << np.uint64(b)
            out[c, w] = bits
    return out


def sensor_mask(bits: np.ndarray, k: int) -> np.ndarray:
    """Per cell, bool: does it touch sensor k? (``bits`` (cells, words) from touch_grid)."""
    return (bits[:, k // WORD_BITS] & np.uint64(1 << (k % WORD_BITS))) != 0
