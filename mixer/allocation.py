"""Control allocation: rotor thrusts to collective thrust and body moments, and back.

The general form of the paper's (16), derived from rotor positions and spin directions (erratum 1:
the page's row 3 has the wrong sign).  Rotor i at ``r_i`` (body FRD) with thrust ``T_i`` along
``−z`` exerts the moment ``r_i × (0, 0, −T_i) = (−y_i T_i, x_i T_i, 0)``; its propeller drag
``δ_i = c_i T_i`` (``c_i = kQ/kT``, m) reacts on the body about ``z`` opposite to its spin ``s_i``
(+1 clockwise seen from above, i.e. spin vector along +z)::

    [T ]   [   1        1      ...]   [T_1]
    [Mx] = [ −y_1     −y_2     ...] · [T_2]
    [My]   [  x_1      x_2     ...]   [...]
    [Mz]   [−s_1 c_1 −s_2 c_2  ...]

For the paper's "+" layout (1 front, 2 right, 3 back, 4 left, 1 and 3 counter-clockwise) this gives
``Mx = la (T4 − T2)``, ``My = la (T1 − T3)`` and ``Mz = c (T1 − T2 + T3 − T4)``, as (15) states.

Saturation (:meth:`Allocation.thrusts`): roll and pitch are kept first, then collective thrust,
then yaw.  When roll and pitch alone cannot fit inside ``0..T_max`` per rotor they are scaled down
together (direction kept); the collective is then moved as little as possible to fit them; yaw gets
what room is left: the moment nearest the request.  A request that fits is met exactly.  The result
is always finite and inside the limits.

Collective before yaw means what it says: when the collective asked for lies outside what the
roll/pitch moment allows with no yaw moment, a yaw moment is given up to bring it closer.  With the
yaw held at zero the rotors of each spin direction must carry equal shares of the drag torque, so a
moment made by one rotor drags its partner of the other spin along: on the "+" frame a full roll
moment from zero collective (``T4 = T_max``, ``T2 = 0``) keeps rotors 1 and 3 at ``T_max/2`` each,
twice the thrust the moment itself needs.  Upside down that thrust pushes toward the ground (the
thrust gate of :mod:`companion.eigenaxis` asks for none there), so the vehicle falls at up to 2 g
while it turns; giving the yaw way, rotor 4 alone makes the moment and the fall is 1.5 g.  The yaw
moment this costs is what one rotor's drag makes (the recovery law damps the spin it leaves, and
the braking half of a flip, at full collective, gives the opposite one back).  Right side up the
same rule gives more collective when an arrest asks for all of it.  The X frame's roll and pitch
use rotors of both spins alike, so a flip about x or y needs no yaw there; its mixed axes do.
Within the yaw-free range of the collective (every normal flight) nothing changes: the yaw is
reduced toward zero as far as needed, never reversed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mixer.airframe import Airframe

_LARGEST = 1e9  # N, N m: requests are clipped here first so that no product overflows


class AllocationError(ValueError):
    """A rotor layout that cannot produce thrust, roll, pitch and yaw independently."""


@dataclass(frozen=True)
class Allocation:
    """Allocation matrix and its inverse for one airframe.

    Attributes
    ----------
    matrix : ndarray, shape (4, n)
        Thrusts (N) to ``[T (N), Mx, My, Mz (N m)]``.
    inverse : ndarray, shape (n, 4)
        Moore-Penrose inverse (exact for four rotors).
    max_thrust : tuple of float, length n
        Per-rotor thrust limit, N.
    """

    matrix: np.ndarray
    inverse: np.ndarray
    max_thrust: tuple[float, ...]

    @classmethod
    def from_airframe(cls, airframe: Airframe) -> Allocation:
        """Build the allocation from rotor positions, spins and coefficients."""
        cols = []
        for rotor in airframe.rotors:
            x, y, _ = rotor.position
            c = rotor.motor.drag_coefficient / rotor.motor.thrust_coefficient
            cols.append([1.0, -y, x, -rotor.spin * c])
        matrix = np.array(cols, dtype=float).T
        if np.linalg.matrix_rank(matrix, tol=1e-9) < 4:
            raise AllocationError(
                "rotor layout cannot produce thrust, roll, pitch and yaw independently "
                f"(allocation rank {np.linalg.matrix_rank(matrix, tol=1e-9)} < 4)")
        inverse = np.linalg.pinv(matrix)
        if np.any(inverse[:, 0] <= 0.0):
            raise AllocationError("rotor layout cannot share the collective thrust among all "
                                  "rotors with positive thrust")
        return cls(matrix, inverse, tuple(r.motor.max_thrust for r in airframe.rotors))

    def __post_init__(self):
        # Plain-float copies of the inverse's columns for the hot loop.
        inv = self.inverse
        object.__setattr__(self, "_cols", tuple(tuple(float(v) for v in inv[:, k])
                                                for k in range(4)))
        object.__setattr__(self, "_rows", tuple(tuple(float(v) for v in row)
                                                for row in self.matrix))
        d, cz = inv[:, 0], inv[:, 3]
        scale = float(np.max(np.abs(d)) * np.max(np.abs(cz))) or 1.0
        object.__setattr__(self, "_vertex_pairs", tuple(
            (i, j, float(d[i] * cz[j] - d[j] * cz[i]))
            for i in range(len(d)) for j in range(i + 1, len(d))
            if abs(d[i] * cz[j] - d[j] * cz[i]) > 1e-9 * scale))

    @property
    def n(self) -> int:
        return self.matrix.shape[1]

    def forward(self, thrusts) -> tuple[float, float, float, float]:
        """Rotor thrusts (N) to ``(T, Mx, My, Mz)``: (16), general form."""
        out = []
        for row in self._rows:
            total = 0.0
            for a, t in zip(row, thrusts):
                total += a * t
            out.append(total)
        return tuple(out)

    def max_moments(self) -> tuple[float, float, float]:
        """The largest moment about body x, y, z (N m): every rotor that adds to it at full
        thrust, the others at zero (``Σ_i max(0, B_ki) T_max,i``, B the rows of (16)).

        This is what PX4's group 0 control 1.0 means (full differential on the rotors of that
        axis): :func:`normalized_wrench` and :func:`wrench_from_normalized` scale by it.
        """
        return tuple(sum(max(a, 0.0) * t for a, t in zip(self._rows[k], self.max_thrust))
                     for k in (1, 2, 3))

    def thrusts(self, thrust: float, mx: float, my: float, mz: float) -> list[float]:
        """Rotor thrusts (N) for a wrench request, with saturation (see module docstring).

        Non-finite requests count as zero.  Every output lies in ``0..max_thrust``.
        """
        thrust, mx, my, mz = _sane(thrust), _sane(mx), _sane(my), _sane(mz)
        d, cx, cy, cz = self._cols
        tmax = self.max_thrust
        n = len(d)
        exact = [d[i] * thrust + cx[i] * mx + cy[i] * my + cz[i] * mz for i in range(n)]
        for i in range(n):
            if not 0.0 <= exact[i] <= tmax[i]:
                return self._saturated(thrust, mx, my, mz)
        return exact

    def _saturated(self, thrust: float, mx: float, my: float, mz: float) -> list[float]:
        """The priority order of the module docstring, for a request that does not fit."""
        d, cx, cy, cz = self._cols
        tmax = self.max_thrust
        n = len(d)
        rp = [cx[i] * mx + cy[i] * my for i in range(n)]
        # Largest scale of roll/pitch for which some collective fits all rotors.
        ratio = [rp[i] / d[i] for i in range(n)]
        scale = 1.0
        for i in range(n):
            for j in range(n):
                spread = ratio[j] - ratio[i]
                if spread > 0.0:
                    room = tmax[j] / d[j] / spread
                    if room < scale:
                        scale = room
        rp = [scale * v for v in rp]
        lo = max(-rp[i] / d[i] for i in range(n))
        hi = min((tmax[i] - rp[i]) / d[i] for i in range(n))
        if lo <= thrust <= hi:
            collective = min(max(thrust, lo), max(lo, hi))
        else:  # only a yaw moment lets the collective come closer: yaw gives way
            least, most = self._collective_range(rp)
            # The yaw-free range is inside the polygon: it bounds the search if none is found.
            least, most = min(least, lo), max(most, hi, lo)
            collective = min(max(thrust, least), most)
        base = [collective * d[i] + rp[i] for i in range(n)]
        # Yaw: the moment closest to the request that keeps every rotor inside its limits (with
        # the collective inside lo..hi, zero is among them: the request is reduced, not reversed).
        ylo, yhi = -_LARGEST, _LARGEST
        for i in range(n):
            if cz[i] > 0.0:
                ylo, yhi = max(ylo, -base[i] / cz[i]), min(yhi, (tmax[i] - base[i]) / cz[i])
            elif cz[i] < 0.0:
                ylo, yhi = max(ylo, (tmax[i] - base[i]) / cz[i]), min(yhi, -base[i] / cz[i])
        yaw = min(max(mz, ylo), yhi) if ylo <= yhi else 0.5 * (ylo + yhi)
        return [min(max(base[i] + yaw * cz[i], 0.0), tmax[i]) for i in range(n)]

    def _collective_range(self, rp) -> tuple[float, float]:
        """Least and most collective (N) any yaw moment allows beside roll/pitch thrusts rp (N).

        The rotors' thrusts ``d_i T + rp_i + z_i M_z`` inside ``0..T_max`` bound a convex polygon
        in ``(T, M_z)``; its extreme collectives lie on vertices, where two rotors of different
        yaw effect sit at a limit each.
        """
        d, _, _, cz = self._cols
        tmax = self.max_thrust
        n = len(d)
        least, most = _LARGEST, -_LARGEST
        for i, j, det in self._vertex_pairs:
            for bi in (-rp[i], tmax[i] - rp[i]):
                for bj in (-rp[j], tmax[j] - rp[j]):
                    c = (bi * cz[j] - bj * cz[i]) / det
                    y = (d[i] * bj - d[j] * bi) / det
                    if c >= least and c <= most:
                        continue  # inside the range found so far: no need to check it
                    for k in range(n):
                        t = d[k] * c + rp[k] + cz[k] * y
                        if t < -1e-9 or t > tmax[k] + 1e-9:
                            break
                    else:
                        least, most = min(least, c), max(most, c)
        return least, most


def _sane(v: float) -> float:
    """A request component clipped to ±_LARGEST, non-finite as zero."""
    if -_LARGEST <= v <= _LARGEST:
        return v
    if v != v:  # NaN
        return 0.0
    return _LARGEST if v > 0.0 else -_LARGEST


class Mixer:
    """The companion's mixer: wrench request to motor commands in 0..1.

    Allocation (with saturation) gives rotor thrusts; the motor model's static inverse turns each
    thrust into the command that holds it.
    """

    def __init__(self, airframe: Airframe):
        from mixer.motor import MotorModel

        self.allocation = Allocation.from_airframe(airframe)
        self.motors = tuple(MotorModel.from_airframe(airframe, i)
                            for i in range(len(airframe.rotors)))

    def commands(self, thrust: float, mx: float, my: float, mz: float) -> list[float]:
        """Motor commands in 0..1 for collective thrust (N) and body moments (N m)."""
        return self.commands_for(self.allocation.thrusts(thrust, mx, my, mz))

    def commands_for(self, thrusts) -> list[float]:
        """Motor commands in 0..1 that hold the given rotor thrusts (N) at steady state."""
        return [min(max(m.command_for_thrust(t), 0.0), 1.0) for m, t in zip(self.motors, thrusts)]


def normalized_wrench(allocation: Allocation, thrust: float, moment) -> tuple[float, ...]:
    """PX4's actuator control group 0 (roll, pitch, yaw −1..1, thrust 0..1) of a wrench.

    Parameters
    ----------
    allocation : Allocation
    thrust : float
        Collective thrust, N; divided by the sum of the rotors' maximal thrusts.
    moment : sequence of 3 float
        Body moment (N m, FRD); each divided by :meth:`Allocation.max_moments`.

    Returns
    -------
    tuple of 4 float
        ``(roll, pitch, yaw, thrust)``, clipped to −1..1 and 0..1 (NaN becomes 0).
    """
    mmax = allocation.max_moments()
    out = [_clip(_sane(moment[k]) / mmax[k], -1.0, 1.0) for k in range(3)]
    out.append(_clip(_sane(thrust) / sum(allocation.max_thrust), 0.0, 1.0))
    return tuple(out)


def wrench_from_normalized(allocation: Allocation, controls) -> tuple[float, float, float, float]:
    """The inverse of :func:`normalized_wrench`: ``(T N, Mx, My, Mz N m)`` of group 0 controls.

    Parameters
    ----------
    allocation : Allocation
    controls : sequence of at least 4 float
        Roll, pitch, yaw (−1..1) and thrust (0..1), PX4's group 0 order.
    """
    mmax = allocation.max_moments()
    return (controls[3] * sum(allocation.max_thrust), controls[0] * mmax[0],
            controls[1] * mmax[1], controls[2] * mmax[2])


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v
