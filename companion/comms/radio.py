"""Link weights of the relay network, Eqs. 1-8.

Theory of operation. Node i transmits with power P_i; node j receives with noise
power sigma_j^2. Under Rayleigh fading the probability that the SNR of the link
i -> j reaches the threshold gamma is (Eq. 3)

    P_r^ij = exp(-sigma_j^2 * gamma * D_ij^alpha / (C_ij * P_i)),

and the link's cost is W_o = -ln(P_r^ij) (Eq. 4). The exponent is computed directly,

    W_o = sigma_j^2 * gamma * D_ij^alpha / (C_ij * P_i),

never as -ln(exp(-x)), which becomes inf once x passes about 745. D_ij is the 3-D
distance. To that come a penalty per metre of line of sight inside buildings,
W_b = W_pb * l_b (Eq. 6; l_b is an input here), and a height penalty W_h = W_ph on
every link of a UAV flying below the minimum altitude (Eq. 7). The total is
W_t = W_o + W_b + W_h (Eq. 8).

Eq. 7 for a link between two low UAVs: W^h_ij is one term of the link ij, present
"if below minimum height", so the link gets W_ph ONCE, whether one or both of its
ends are low UAVs. "Below" is strict (z < min_uav_altitude_m, z up in the local
ENU frame); ground nodes never draw the penalty.

Range (PAPER-NOTES): with ``range_policy="cut"`` a link longer than ``max_range_m``
weighs ``range_cut_weight + W_t``: large and finite, so a spanning tree still spans
every node and the order among cut links is kept. With ``"none"`` Eq. 3 alone
punishes distance.

Different radios (`NodeRadios`): node i has its own transmit power P_i, receiver
noise sigma_i^2 and antenna gain g_i, and the link constant is C_ij = g_i * g_j
(both antennas' gains; shadowing is not modelled). Then W_ij != W_ji in general;
`undirected_weights` gives max(W_ij, W_ji), the weaker direction, which the spanning
tree and the metrics use (PAPER-NOTES). Without per-node radios every node has the
scenario's P, sigma^2 and C_ij = C, and W_t is exactly symmetric: D_ij and D_ji are
computed from differences that are exact negatives of each other, so every later
operation sees identical operands.

Zero weights are real links: two coincident nodes in free space have W_t = 0.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numba import njit

from protocol.fields import check
from protocol.params import RadioParams

__all__ = [
    "NodeRadios",
    "low_uav_mask",
    "distances_m",
    "link_constant",
    "pair_weights",
    "fan_weights",
    "weight_matrix",
    "weight_rows",
    "undirected_weights",
]

log = logging.getLogger(__name__)


def _positive_vector(name: str, value: object) -> np.ndarray:
    arr = np.array(value, dtype=np.float64)
    check(arr.ndim == 1, name, value, "must be a 1-D array, one value per node")
    check(bool((np.isfinite(arr) & (arr > 0)).all()), name, value,
          "every entry must be a finite number > 0")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class NodeRadios:
    """Per-node radio hardware, one entry per node in matrix order.

    ``antenna_gain`` is g_i; a link's constant is C_ij = g_i * g_j (ours: the paper
    gives one C for all links, Table 1). ``noise_power_w`` is the node's noise as a
    receiver (sigma_j^2 of Eq. 3).
    """

    tx_power_w: np.ndarray  # P_i, W
    noise_power_w: np.ndarray  # sigma_i^2, W
    antenna_gain: np.ndarray  # g_i, dimensionless

    def __post_init__(self) -> None:
        for name in ("tx_power_w", "noise_power_w", "antenna_gain"):
            object.__setattr__(self, name, _positive_vector(name, getattr(self, name)))
        n = len(self.tx_power_w)
        for name in ("noise_power_w", "antenna_gain"):
            check(len(getattr(self, name)) == n, name, getattr(self, name),
                  f"must have one entry per node ({n}, like tx_power_w)")

    @classmethod
    def uniform(cls, radio: RadioParams, n: int) -> NodeRadios:
        """n identical radios of ``radio``; g_i = sqrt(C) so that g_i * g_j = C."""
        g = np.sqrt(radio.antenna_gain)
        return cls(np.full(n, radio.tx_power_w), np.full(n, radio.noise_power_w),
                   np.full(n, g))

    def __len__(self) -> int:
        return len(self.tx_power_w)

    def subset(self, index: np.ndarray | list[int]) -> NodeRadios:
        """The radios of the nodes ``index``, in that order."""
        idx = np.asarray(index, dtype=np.intp)
        return NodeRadios(self.tx_power_w[idx], self.noise_power_w[idx],
                          self.antenna_gain[idx])


def _positions(pos_m: object, name: str = "pos_m") -> np.ndarray:
    pos = np.asarray(pos_m, dtype=np.float64)
    if pos.ndim < 2 or pos.shape[-1] != 3:
        raise ValueError(f"{name}: expected shape (..., n, 3), got {pos.shape}")
    if not np.isfinite(pos).all():
        raise ValueError(f"{name}: every coordinate must be finite")
    return pos


def _node_flags(is_uav: object, n: int) -> np.ndarray:
    flags = np.asarray(is_uav)
    if flags.shape != (n,) or flags.dtype != np.bool_:
        raise ValueError(f"is_uav: expected a bool array of shape ({n},), got "
                         f"{flags.dtype} {flags.shape}")
    return flags


def low_uav_mask(pos_m: np.ndarray, is_uav: np.ndarray, radio: RadioParams) -> np.ndarray:
    """Nodes that draw the Eq. 7 penalty: UAVs strictly below min_uav_altitude_m."""
    pos = _positions(pos_m)
    flags = _node_flags(is_uav, pos.shape[-2])
    return flags & (pos[..., 2] < radio.min_uav_altitude_m)


def _distance_m(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a - b| over the last axis (x, y, z) of broadcastable (..., 3) arrays. The squares
    are added in the order x, y, z, as a sum over that axis adds them (the same bits),
    without its (..., 3) temporaries and strided reduction: about 5x faster."""
    dx = a[..., 0] - b[..., 0]
    dy = a[..., 1] - b[..., 1]
    dz = a[..., 2] - b[..., 2]
    return np.sqrt(dx * dx + dy * dy + dz * dz)


def distances_m(pos_m: np.ndarray) -> np.ndarray:
    """D_ij, the (..., n, n) 3-D distance matrix of (..., n, 3) positions."""
    pos = _positions(pos_m)
    return _distance_m(pos[..., :, None, :], pos[..., None, :, :])


def link_constant(radio: RadioParams, radios: NodeRadios | None, n: int) -> np.ndarray | float:
    """sigma_j^2 * gamma / (C_ij * P_i) of Eq. 3 for every directed pair, (n, n) or scalar."""
    if radios is None:
        return radio.noise_power_w * radio.snr_threshold / (radio.antenna_gain * radio.tx_power_w)
    if len(radios) != n:
        raise ValueError(f"radios: expected {n} nodes, got {len(radios)}")
    p_i = radios.tx_power_w[:, None]
    sigma2_j = radios.noise_power_w[None, :]
    c_ij = radios.antenna_gain[:, None] * radios.antenna_gain[None, :]
    return sigma2_j * radio.snr_threshold / (c_ij * p_i)


def _power(d_m: np.ndarray, alpha: float) -> np.ndarray:
    """D^alpha of Eq. 3. The integer exponents 2, 3 and 4 (Table 1 has 3) are repeated
    products, within 2 ulp of pow's and about twenty times faster than numpy's pow."""
    if alpha == 3.0:
        return d_m * d_m * d_m
    if alpha == 2.0:
        return d_m * d_m
    if alpha == 4.0:
        sq = d_m * d_m
        return sq * sq
    return d_m**alpha


def _total_weight(
    d_m: np.ndarray,
    inside_m: np.ndarray,
    low_link: np.ndarray,
    coef: np.ndarray | float,
    radio: RadioParams,
) -> np.ndarray:
    # Eqs. 3-4, directly: W_o = sigma_j^2 gamma D^alpha / (C_ij P_i). An overflow is
    # reported below as an error naming the link length.
    with np.errstate(over="ignore"):
        w = coef * _power(d_m, radio.path_loss_exponent)
    # Eq. 6: W_b = W_pb * l_b.
    w = w + radio.building_penalty_per_m * inside_m
    # Eq. 7: W_h = W_ph, once per link with a low UAV at either end.
    w = w + np.where(low_link, radio.height_penalty, 0.0)
    if radio.range_policy == "cut":
        w = w + np.where(d_m > radio.max_range_m, radio.range_cut_weight, 0.0)
    if not np.isfinite(w).all():
        worst = float(np.max(d_m))
        raise ValueError(f"pos_m: a link weight overflows float64 (longest link {worst:.3g} m)")
    return w


def _inside(inside_m: object, shape: tuple[int, ...], name: str = "inside_m") -> np.ndarray:
    arr = np.asarray(inside_m, dtype=np.float64)
    try:
        arr = np.broadcast_to(arr, shape)
    except ValueError:
        raise ValueError(f"{name}: shape {arr.shape} does not match {shape}") from None
    if not (np.isfinite(arr) & (arr >= 0)).all():
        raise ValueError(f"{name}: in-building lengths must be finite and >= 0")
    return arr


def pair_weights(
    pos_m: np.ndarray,
    i: np.ndarray,
    j: np.ndarray,
    inside_m: np.ndarray,
    is_uav: np.ndarray,
    radio: RadioParams,
    radios: NodeRadios | None = None,
) -> np.ndarray:
    """W_t (Eq. 8) of the directed links i[p] -> j[p] (transmitter i, receiver j).

    ``pos_m`` is (..., n, 3): a leading batch of configurations is allowed.
    ``inside_m`` holds l_b of each pair, shape (..., P). Returns (..., P).
    """
    pos = _positions(pos_m)
    n = pos.shape[-2]
    flags = _node_flags(is_uav, n)
    ii = np.asarray(i, dtype=np.intp)
    jj = np.asarray(j, dtype=np.intp)
    if ii.ndim != 1 or ii.shape != jj.shape:
        raise ValueError(f"i, j: expected two 1-D index arrays of one length, got "
                         f"{ii.shape} and {jj.shape}")
    if ii.size and (min(ii.min(), jj.min()) < 0 or max(ii.max(), jj.max()) >= n):
        raise ValueError(f"i, j: node indices must lie in [0, {n})")
    out_shape = pos.shape[:-2] + ii.shape
    lb = _inside(inside_m, out_shape)
    d = _distance_m(pos[..., ii, :], pos[..., jj, :])
    low = flags & (pos[..., 2] < radio.min_uav_altitude_m)
    low_link = low[..., ii] | low[..., jj]
    coef = link_constant(radio, radios, n)
    if not np.isscalar(coef):
        coef = coef[ii, jj]
    return _total_weight(d, lb, low_link, coef, radio)


def fan_weights(
    hub_m: np.ndarray,
    hub_is_uav: bool,
    spokes_m: np.ndarray,
    spokes_is_uav: np.ndarray,
    inside_m: np.ndarray,
    radio: RadioParams,
) -> np.ndarray:
    """W_t (Eq. 8) of the links hub[k] -> spokes[k, j] with one radio for all nodes: the
    planner's K candidate positions of its UAV against the n_f fixed nodes at each one's
    time. ``hub_m`` (K, 3), ``spokes_m`` (K, n_f, 3), ``inside_m`` (K, n_f) l_b; returns
    (K, n_f), the same values `pair_weights` gives for node 0 -> 1..n_f of the (K, n, 3)
    configurations, without assembling them.

    The compiled `_fan_kernel` computes them in one pass, with the operations of
    `_total_weight` in its order (the same bits). Input it cannot take (an exponent
    other than 2, 3 or 4, a non-finite coordinate or length, a negative length, an
    overflowing weight) goes through the numpy path, which gives the value or the
    error."""
    w = _fan_compiled(hub_m, hub_is_uav, spokes_m, spokes_is_uav, inside_m, radio)
    if w is not None:
        return w
    return _fan_weights_numpy(hub_m, hub_is_uav, spokes_m, spokes_is_uav, inside_m, radio)


def _kernel_radio(radio: RadioParams) -> tuple | None:
    """The kernels' one-radio parameters (coef, alpha, floor, W_pb, W_ph, cut, range,
    cut weight); None for an exponent they do not take (2, 3 and 4 are repeated
    products, as `_power`)."""
    alpha = radio.path_loss_exponent
    if alpha not in (2.0, 3.0, 4.0):
        return None
    return (float(link_constant(radio, None, 1)), int(alpha), radio.min_uav_altitude_m,
            radio.building_penalty_per_m, radio.height_penalty, radio.range_policy == "cut",
            radio.max_range_m, radio.range_cut_weight)


def _fan_compiled(hub_m, hub_is_uav, spokes_m, spokes_is_uav, inside_m, radio: RadioParams
                  ) -> np.ndarray | None:
    """`fan_weights` by `_fan_kernel`, or None for input it cannot take (other shapes,
    dtypes or exponents; a non-finite or negative value; an overflow)."""
    params = _kernel_radio(radio)
    try:
        hub = np.asarray(hub_m, dtype=np.float64)
        spokes = np.asarray(spokes_m, dtype=np.float64)
        lb = np.asarray(inside_m, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    flags = np.asarray(spokes_is_uav)
    if not (params is not None and hub.ndim == 2 and hub.shape[1] == 3 and spokes.ndim == 3
            and spokes.shape[0] == hub.shape[0] and spokes.shape[2] == 3
            and flags.dtype == np.bool_ and flags.shape == spokes.shape[1:2]
            and lb.shape == spokes.shape[:2]):
        return None
    out = np.empty(lb.shape)
    ok = _fan_kernel(hub, bool(hub_is_uav), spokes, flags, lb, *params, out)
    return out if ok else None


@njit(cache=True, nogil=True)
def _fan_kernel(hub, hub_is_uav, spokes, spokes_is_uav, lb, coef, alpha, floor, w_pb,
                w_ph, cut, max_range_m, cut_w, out):
    """`fan_weights` in one pass (`_link_weight` per link); False (out unfinished) at
    the first input the numpy path must judge."""
    k_n, j_n = lb.shape
    for k in range(k_n):
        hx = hub[k, 0]
        hy = hub[k, 1]
        hz = hub[k, 2]
        if not (np.isfinite(hx) and np.isfinite(hy) and np.isfinite(hz)):
            return False
        hub_low = hub_is_uav and hz < floor
        for j in range(j_n):
            sx = spokes[k, j, 0]
            sy = spokes[k, j, 1]
            sz = spokes[k, j, 2]
            lbj = lb[k, j]
            if not (np.isfinite(sx) and np.isfinite(sy) and np.isfinite(sz)
                    and np.isfinite(lbj) and lbj >= 0.0):
                return False
            w = _link_weight(hx - sx, hy - sy, hz - sz, lbj,
                             hub_low or (spokes_is_uav[j] and sz < floor), coef, alpha,
                             w_pb, w_ph, cut, max_range_m, cut_w)
            if not np.isfinite(w):
                return False
            out[k, j] = w
    return True


def _fan_weights_numpy(hub_m, hub_is_uav, spokes_m, spokes_is_uav, inside_m,
                       radio: RadioParams) -> np.ndarray:
    """`fan_weights` in numpy: the reference of `_fan_kernel`, and its errors."""
    hub = _positions(hub_m, "hub_m")
    spokes = _positions(spokes_m, "spokes_m")
    d = _distance_m(hub[:, None, :], spokes)
    floor = radio.min_uav_altitude_m
    low_link = (bool(hub_is_uav) & (hub[:, 2] < floor))[:, None] | (
        np.asarray(spokes_is_uav, dtype=np.bool_) & (spokes[..., 2] < floor))
    lb = _inside(inside_m, d.shape)
    return _total_weight(d, lb, low_link, link_constant(radio, None, 1), radio)


def weight_matrix(
    pos_m: np.ndarray,
    is_uav: np.ndarray,
    inside_m: np.ndarray,
    radio: RadioParams,
    radios: NodeRadios | None = None,
) -> np.ndarray:
    """The full W_t matrix (Eq. 8), entry [i, j] for the link i -> j, zero diagonal.

    ``pos_m`` is (..., n, 3) and ``inside_m`` the matching (..., n, n) l_b matrix
    (its diagonal is ignored). Symmetric exactly when ``radios`` is None.
    """
    if radios is None:
        w = _rows_compiled(pos_m, None, is_uav, inside_m, radio)
        if w is not None:
            return w
    pos = _positions(pos_m)
    n = pos.shape[-2]
    flags = _node_flags(is_uav, n)
    lb = _inside(inside_m, pos.shape[:-1] + (n,))
    d = distances_m(pos)
    low = flags & (pos[..., 2] < radio.min_uav_altitude_m)
    low_link = low[..., :, None] | low[..., None, :]
    w = _total_weight(d, lb, low_link, link_constant(radio, radios, n), radio)
    diag = np.arange(n)
    w[..., diag, diag] = 0.0
    return w


def weight_rows(
    pos_m: np.ndarray,
    n_rows: int,
    is_uav: np.ndarray,
    inside_m: np.ndarray,
    radio: RadioParams,
) -> np.ndarray:
    """Rows 0..n_rows - 1 of `weight_matrix` with one radio for all nodes, (..., n_rows, n),
    the same values: the links out of the first n_rows nodes (a placement's UAVs), when
    the block among the others does not change. ``inside_m`` is their (..., n_rows, n) l_b."""
    w = _rows_compiled(pos_m, n_rows, is_uav, inside_m, radio)
    if w is not None:
        return w
    pos = _positions(pos_m)
    n = pos.shape[-2]
    if isinstance(n_rows, bool) or not isinstance(n_rows, int | np.integer) \
            or not 0 <= n_rows <= n:
        raise ValueError(f"n_rows: must be an integer in [0, {n}], got {n_rows!r}")
    flags = _node_flags(is_uav, n)
    lb = _inside(inside_m, pos.shape[:-2] + (n_rows, n))
    d = _distance_m(pos[..., :n_rows, None, :], pos[..., None, :, :])
    low = flags & (pos[..., 2] < radio.min_uav_altitude_m)
    low_link = low[..., :n_rows, None] | low[..., None, :]
    w = _total_weight(d, lb, low_link, link_constant(radio, None, n), radio)
    diag = np.arange(n_rows)
    w[..., diag, diag] = 0.0
    return w


def _rows_compiled(pos_m, n_rows, is_uav, inside_m, radio: RadioParams) -> np.ndarray | None:
    """Rows 0..n_rows - 1 (None: all) of the one-radio `weight_matrix` by `_rows_kernel`,
    or None for input it cannot take (other shapes, dtypes or exponents; a non-finite or
    negative value; an overflow): the numpy path then gives the value or the error."""
    params = _kernel_radio(radio)
    try:
        pos = np.asarray(pos_m, dtype=np.float64)
        lb = np.asarray(inside_m, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    flags = np.asarray(is_uav)
    if params is None or pos.ndim < 2 or pos.shape[-1] != 3:
        return None
    n = pos.shape[-2]
    rows = n if n_rows is None else n_rows
    if isinstance(rows, bool) or not isinstance(rows, int | np.integer) or not 0 <= rows <= n:
        return None
    if flags.dtype != np.bool_ or flags.shape != (n,) or lb.shape != pos.shape[:-2] + (rows, n) \
            or lb.size == 0:
        return None
    out = np.empty(lb.shape)
    ok = _rows_kernel(pos.reshape(-1, n, 3), flags, lb.reshape(-1, rows, n), *params,
                      out.reshape(-1, rows, n))
    return out if ok else None


@njit(cache=True, nogil=True, inline="always")
def _link_weight(dx, dy, dz, lb, low_link, coef, alpha, w_pb, w_ph, cut, max_range_m,
                 cut_w):
    """W_t (Eq. 8) of one link with `_distance_m`'s and `_total_weight`'s operations in
    their order (the same bits): D = sqrt(dx dx + dy dy + dz dz), coef D^alpha (repeated
    products, as `_power`), + W_pb l_b (Eq. 6), + W_ph or 0 (Eq. 7), + the cut or 0."""
    d = np.sqrt(dx * dx + dy * dy + dz * dz)
    if alpha == 3:
        p = d * d * d
    elif alpha == 2:
        p = d * d
    else:
        sq = d * d
        p = sq * sq
    w = coef * p
    w = w + w_pb * lb
    w = w + (w_ph if low_link else 0.0)
    if cut:
        w = w + (cut_w if d > max_range_m else 0.0)
    return w


@njit(cache=True, nogil=True)
def _rows_kernel(pos, is_uav, lb, coef, alpha, floor, w_pb, w_ph, cut, max_range_m, cut_w,
                 out):
    """`_rows_compiled`'s pass over (B, n, 3) positions and (B, rows, n) l_b; False
    (out unfinished) at the first input the numpy path must judge."""
    n_b, rows, n = lb.shape
    for b in range(n_b):
        for i in range(n):
            if not (np.isfinite(pos[b, i, 0]) and np.isfinite(pos[b, i, 1])
                    and np.isfinite(pos[b, i, 2])):
                return False
        for i in range(rows):
            low_i = is_uav[i] and pos[b, i, 2] < floor
            for j in range(n):
                lbj = lb[b, i, j]
                if not (np.isfinite(lbj) and lbj >= 0.0):
                    return False
                if i == j:
                    out[b, i, j] = 0.0
                    continue
                w = _link_weight(pos[b, i, 0] - pos[b, j, 0], pos[b, i, 1] - pos[b, j, 1],
                                 pos[b, i, 2] - pos[b, j, 2], lbj,
                                 low_i or (is_uav[j] and pos[b, j, 2] < floor), coef, alpha,
                                 w_pb, w_ph, cut, max_range_m, cut_w)
                if not np.isfinite(w):
                    return False
                out[b, i, j] = w
    return True


def undirected_weights(weights: np.ndarray) -> np.ndarray:
    """max(W_ij, W_ji): a link is as good as its weaker direction (PAPER-NOTES)."""
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim < 2 or w.shape[-1] != w.shape[-2]:
        raise ValueError(f"weights: expected shape (..., n, n), got {w.shape}")
    return np.maximum(w, np.swapaxes(w, -1, -2))
