"""
Projection of a position onto a :class:`lhd_smpc.path.ReferencePath`: its closest point.

A windowed search around the previous progress keeps the progress on its branch (a figure
eight's crossing, a hairpin); a full search, given the pose's heading, picks the branch along
the heading; Newton steps on the curve refine the chord result (exact on circles).
"""

import bisect
from dataclasses import dataclass
import math

from lhd_smpc.geometry import wrap_angle
from lhd_smpc.validation import finite_number, NUMPY_REALS
import numpy as np


@dataclass(frozen=True)
class ProjectionSettings:
    """
    How :meth:`ReferencePath.project` searches for the closest point.

    :param window_behind: the windowed search covers ``[s_hint - window_behind, s_hint +
        window_ahead]`` [m]
    :param window_ahead: see ``window_behind`` [m]
    :param lost_distance: a windowed result farther than this from the pose triggers a full search,
        and a final result farther than this sets ``lost`` [m]
    :param branch_margin: in a full search given the pose's heading, the local distance minima
        within this much of the nearest are branches of about the same distance (a figure
        eight's crossing), and the one whose tangent is nearest the heading is taken [m]
    :raises ValueError: naming the field, for a non-finite or non-positive value
    """

    window_behind: float = 2.0
    window_ahead: float = 6.0
    lost_distance: float = 3.0
    branch_margin: float = 1.0

    def __post_init__(self):
        for name in ('window_behind', 'window_ahead', 'lost_distance', 'branch_margin'):
            finite_number(name, getattr(self, name), 0.0, strict=True)


_DEFAULT_SETTINGS = ProjectionSettings()


@dataclass(frozen=True)
class Projection:
    """
    The closest point of a path to a position.

    :param s: arc length of the closest point [m], in ``[0, length)`` (closed) or
        ``[0, length]`` (open)
    :param point: the closest point ``(x, y)`` [m]
    :param heading: tangent angle there, in (-pi, pi] [rad]
    :param curvature: signed curvature there, left positive [1/m]
    :param lateral: signed offset of the position from the path along the left normal, left
        positive [m] (the displacement error ``e_d`` of §II.C)
    :param distance: Euclidean distance from the position to ``point`` [m]
    :param lost: the position is farther than ``lost_distance`` from the path even after a full
        search
    :param full_search: the whole path was searched (no hint, or the windowed search failed)
    """

    s: float
    point: np.ndarray
    heading: float
    curvature: float
    lateral: float
    distance: float
    lost: bool
    full_search: bool


class PathProjection:
    """
    The projection of :class:`lhd_smpc.path.ReferencePath`, as its methods.

    It searches the chords between the knots (:meth:`_set_chords`, called by the constructor)
    and refines on the curve: the path's segment search (``_inner_list``) and evaluation
    (``_evaluate_scalar``).
    """

    def _set_chords(self, s, xy):
        """Store the chords between the knots ``s``, ``xy`` (after ``closed`` and ``length``)."""
        # Segment data for the projection: chords between knots, as contiguous arrays (twice
        # over for a closed path, so that any window is one slice, even across s = 0).
        self._segments = len(s) - 1
        repeat = 2 if self.closed else 1
        chord = np.diff(xy, axis=0)
        chord2 = np.maximum(np.einsum('ij,ij->i', chord, chord), 1e-300)
        self._seg_x = np.tile(xy[:-1, 0], repeat)
        self._seg_y = np.tile(xy[:-1, 1], repeat)
        self._seg_dx = np.tile(chord[:, 0], repeat)
        self._seg_dy = np.tile(chord[:, 1], repeat)
        self._seg_inv2 = np.tile(1.0 / chord2, repeat)
        self._seg_s = np.concatenate([s[:-1] + lap * self.length for lap in range(repeat)])
        self._seg_len = np.tile(np.sqrt(chord2), repeat)
        self._seg_s_list = self._seg_s.tolist()
        self._seg_len_list = self._seg_len.tolist()
        self._s_list = s.tolist()

    def project(self, xy, s_hint=None, settings=None, heading=None):
        """
        Return the closest point of the path to ``xy``, interpolated along the curve.

        With ``s_hint`` (the previous progress) only the window ``[s_hint - window_behind,
        s_hint + window_ahead]`` is searched (on a closed path shorter than the window, the
        whole loop around the hint) and, of the local distance minima there, the one nearest to
        ``s_hint`` is taken: at a figure eight's crossing or a hairpin the progress stays on
        its branch. Without a hint, when the window's answer is farther than ``lost_distance``
        or lies on the window's edge, the whole path is searched; there, given ``heading``, of
        the local minima within ``branch_margin`` of the nearest the one whose tangent is
        nearest the heading is taken, so that a pose on a crossing finds its own branch (a
        vehicle driving forward along the path; rear-first, pass the heading plus pi). The
        chord result is refined by Newton steps on the curve (exact on circles).

        :param xy: position ``(x, y)`` [m]
        :param s_hint: previous progress [m], or ``None``
        :param settings: :class:`ProjectionSettings` (defaults if ``None``)
        :param heading: heading of the pose [rad], or ``None`` (distance alone)
        :raises ValueError: non-finite ``xy``, ``s_hint`` or ``heading``
        """
        try:
            px, py = float(xy[0]), float(xy[1])
        except (TypeError, IndexError, ValueError):
            raise ValueError(f'xy: expected two numbers (x, y), got {xy!r}') from None
        if not (math.isfinite(px) and math.isfinite(py)):
            raise ValueError(f'xy: must be finite, got ({px!r}, {py!r})')
        if heading is not None:
            heading = finite_number('heading', heading, types=NUMPY_REALS)
        return Projection(*self._project(px, py, s_hint, settings, heading))

    def _project(self, px, py, s_hint, settings, heading=None):
        """Return the fields of :meth:`project`'s result in order, for finite floats px, py."""
        settings = settings or _DEFAULT_SETTINGS
        found = None
        if s_hint is not None:
            s_hint = float(s_hint)
            if not math.isfinite(s_hint):
                raise ValueError(f's_hint: must be finite, got {s_hint!r}')
            found = self._window_search(px, py, s_hint, settings)
        full = found is None
        if found is not None:
            s, x, y, heading_found, curvature = self._refine(px, py, *found)
            if (px - x) ** 2 + (py - y) ** 2 > settings.lost_distance ** 2:
                full = True
        if full:
            s, x, y, tangent, curvature = self._refine(
                px, py, *self._full_search(px, py, heading, settings))
        else:
            tangent = heading_found
        distance = math.hypot(px - x, py - y)
        lateral = -(px - x) * math.sin(tangent) + (py - y) * math.cos(tangent)
        return (s, np.array((x, y)), wrap_angle(tangent), curvature, lateral, distance,
                distance > settings.lost_distance, full)

    def _chord_distances(self, px, py, window):
        """Return ``(t, d2)`` of the segments in ``window``: chord parameter, squared distance."""
        x, y = self._seg_x[window], self._seg_y[window]
        dx, dy = self._seg_dx[window], self._seg_dy[window]
        t = ((px - x) * dx + (py - y) * dy) * self._seg_inv2[window]
        np.maximum(t, 0.0, out=t)
        np.minimum(t, 1.0, out=t)
        return t, (x + t * dx - px) ** 2 + (y + t * dy - py) ** 2

    def _full_search(self, px, py, heading=None, settings=_DEFAULT_SETTINGS):
        """
        Return ``(segment, t)`` of the globally closest chord point.

        Given ``heading``: of the local minima within ``branch_margin`` of the closest, the one
        whose chord direction is nearest the heading.
        """
        t, d2 = self._chord_distances(px, py, slice(0, self._segments))
        best = int(np.argmin(d2))
        if heading is None or self._segments < 3:
            return best, float(t[best])
        reach = (math.sqrt(d2[best]) + settings.branch_margin) ** 2
        if self.closed:
            before, after = np.roll(d2, 1), np.roll(d2, -1)
        else:
            before = np.concatenate(([np.inf], d2[:-1]))
            after = np.concatenate((d2[1:], [np.inf]))
        candidates = np.flatnonzero((d2 <= reach) & (d2 <= before) & (d2 <= after))
        if candidates.size > 1:
            direction = np.arctan2(self._seg_dy[candidates], self._seg_dx[candidates])
            misalignment = np.abs(wrap_angle(direction - heading))
            best = int(candidates[int(np.argmin(misalignment))])
        return best, float(t[best])

    def _window_search(self, px, py, s_hint, settings):
        """Return ``(segment, t)`` of the local minimum nearest the hint, or ``None``."""
        length = self.length
        if self.closed:
            behind, ahead = settings.window_behind, settings.window_ahead
            if behind + ahead >= length:
                # The whole loop but a sliver, split around the hint as the window would be.
                scale = length * (1.0 - 1e-6) / (behind + ahead)
                behind, ahead = behind * scale, ahead * scale
            low = (s_hint - behind) % length
            first = self._segment_of(low)
            last = self._segment_of((low + behind + ahead) % length)
            if low + behind + ahead >= length and last <= first:
                last += self._segments  # across s = 0: the segments are there twice over
            s_hint = (s_hint - self._s_list[first]) % length + self._s_list[first]
        else:
            s_hint = min(max(s_hint, 0.0), length)
            first = self._segment_of(max(s_hint - settings.window_behind, 0.0))
            last = self._segment_of(min(s_hint + settings.window_ahead, length))
        t, d2 = self._chord_distances(px, py, slice(first, last + 1))
        count = last - first + 1
        if count == 1:
            candidates = [0]
        else:
            inner = d2[1:-1]
            minimum = inner <= d2[:-2]
            minimum &= inner <= d2[2:]
            candidates = [index + 1 for index in minimum.nonzero()[0].tolist()]
            # A minimum clipped to the window's outer edge may continue outside: trusted only
            # at an end of an open path.
            if d2[0] <= d2[1] and (t[0] > 0.0 or (not self.closed and first == 0)):
                candidates.insert(0, 0)
            if d2[-1] <= d2[-2] and (t[-1] < 1.0 or (not self.closed
                                                     and last == self._segments - 1)):
                candidates.append(count - 1)
        if not candidates:
            return None
        limit = settings.lost_distance ** 2
        best = None
        best_gap = math.inf
        seg_s, seg_len = self._seg_s_list, self._seg_len_list
        for candidate in candidates:
            if d2[candidate] > limit and best is not None:
                continue
            index = first + candidate
            gap = abs(seg_s[index] + float(t[candidate]) * seg_len[index] - s_hint)
            if best is None or d2[best] > limit or gap < best_gap:
                best, best_gap = candidate, gap
        return (first + best) % self._segments, float(t[best])

    def _segment_of(self, s):
        # The segment i with s_i <= s < s_i+1, clamped to the first and the last.
        return bisect.bisect_right(self._inner_list, s)

    def _refine(self, px, py, index, t):
        """
        Return ``(s, x, y, heading, curvature)`` after Newton steps on ``(p - P(s)) . T(s) = 0``.

        Starts from the chord projection; steps are limited to one segment length.
        """
        s0, s1 = self._s_list[index], self._s_list[index + 1]
        limit = s1 - s0
        s = s0 + t * limit
        for _ in range(4):
            x, y, heading, curvature = self._evaluate_scalar(s)
            cos_h, sin_h = math.cos(heading), math.sin(heading)
            dx, dy = px - x, py - y
            along = dx * cos_h + dy * sin_h
            slope = 1.0 - curvature * (dy * cos_h - dx * sin_h)
            step = along / slope if slope > 0.1 else along
            if abs(step) < 1e-9:
                break
            step = min(max(step, -limit), limit)
            s_new = s + step
            if self.closed:
                s_new %= self.length
            else:
                s_new = min(max(s_new, 0.0), self.length)
            if s_new == s:
                break
            s = s_new
        else:
            x, y, heading, curvature = self._evaluate_scalar(s)
        return s, x, y, heading, curvature
