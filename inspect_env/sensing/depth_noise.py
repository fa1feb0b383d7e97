"""D405 depth error model: what a stereo depth frame does to a perfect planar-z render.

Every stereo error is modelled where it arises, in disparity. With disparity ``d = f B / Z``
[px], an error ``e`` [px] gives ``1 / Z' = 1 / Z + e / (f B)``, so errors are summed as an
inverse-depth error ``k = e / (f B)`` [1/m] and applied once: ``Z' = Z / (1 + Z k)``. To first
order ``dZ = -Z^2 e / (f B)``, the datasheet's ``sigma(Z) = Z^2 dd / (f B)``. Disparities are
stated in pixels of the 848-wide calibration; at another resolution ``f`` and ``e`` scale
together, so the metric error does not depend on the chosen (decimated) resolution. The scale
is read from ``fx`` (426.6 px at 848 wide), so a crop (the env's ROI ray-cast) gets the same
noise, min-Z and correlation length as the full frame it comes from.

Terms, their defaults and where they come from (``*_on`` switches a term, ``*_scale``
multiplies its magnitude):

- axial: i.i.d. disparity noise, sigma = ``subpixel_px`` = 0.08 px (Intel's D400 RMS-error
  formula with its typical subpixel value; 0.4 mm at 0.2 m, 2.6 mm at 0.5 m).
- correlated: a per-frame random disparity field, nodes every ``correlated_length_px`` = 64 px
  (848 scale), sigma 0.012 px per node, bilinearly upsampled. Stereo matching windows and
  semi-global smoothing correlate errors over tens of pixels; the sizes are ours, chosen so a
  plane fit on the default ROI picks up ~0.07 deg (median) of frame-to-frame jitter.
- systematic (per episode, :func:`sample_episode_error`): a disparity offset (sigma 0.05 px,
  an imager yaw mismatch of ~1e-4 rad: 1.6 mm at 0.5 m, inside the datasheet's 2 % at 50 cm)
  and a disparity tilt (sigma 1.5e-4 px per px on each axis: a focal-length mismatch across
  x, a relative roll across y). Sizes ours, chosen so plane fits show ~0.12 deg median error
  from this term alone (tilt angle ~ Z g / B), the order of the paper's 0.4 deg final error
  on hardware (which also holds control error).

- flying pixels: at depth discontinuities (a jump > 2 % of depth between neighbours) one pixel
  of each pair is, with probability 0.5, replaced by a random mixture of the two depths, as
  stereo windows straddling an edge do.
- holes: i.i.d. drop-outs (0.5 % of pixels) and low-texture holes: the sim has no texture, so
  low texture is a smooth random mask (a thresholded, upsampled random field with nodes every
  160 px, covering 2 % of the frame), drawn per frame. Both are our choices.
- range: depth below the D405 min-Z of the resolution (datasheet table) or beyond
  ``far_z_m`` = 1.0 m (our choice, twice the ideal range) reads 0.
- quantisation: depth units of 0.1 mm (the D405 default depth scale).

Randomness comes only from the ``numpy.random.Generator`` passed in (the env's ``np_random``).
What each term does to a plane fit, measured, is in ``docs/perception.md``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields
from statistics import NormalDist
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from inspect_env.core.config import require
from inspect_env.core.constants import (
    D405_BASELINE_M,
    D405_DEPTH_UNIT_M,
    D405_FX_848_PX,
    D405_SUBPIXEL_PX,
)
from inspect_env.core.errors import PerceptionError
from inspect_env.core.intrinsics import Intrinsics, d405_min_z_m

_REF_W = 848.0


def _to_848(intr: Intrinsics) -> float:
    """848-wide calibration pixels per pixel of this stream, read from the focal length (not
    the width) so a crop of a frame, with its shifted principal point, keeps the same noise."""
    return D405_FX_848_PX / intr.fx


@dataclass(frozen=True)
class DepthNoiseConfig:
    """Switches, scales and parameters of every error term; disparities in 848-wide px."""

    axial_on: bool = True
    axial_scale: float = 1.0
    subpixel_px: float = D405_SUBPIXEL_PX  # 0.08 px, Intel's typical subpixel RMS
    baseline_m: float = D405_BASELINE_M  # 18 mm, datasheet
    correlated_on: bool = True
    correlated_scale: float = 1.0
    correlated_sigma_px: float = 0.012  # per node (ours)
    correlated_length_px: float = 64.0  # node spacing, 848-wide px (ours)
    systematic_on: bool = True
    systematic_scale: float = 1.0
    bias_sigma_px: float = 0.05  # per episode (ours; within the 2 % accuracy spec)
    tilt_sigma_px_per_px: float = 1.5e-4  # per episode and axis (ours)
    flying_on: bool = True
    flying_scale: float = 1.0
    flying_probability: float = 0.5  # per edge pixel pair (ours)
    flying_edge_rel: float = 0.02  # neighbour jump / depth that makes an edge (ours)
    holes_on: bool = True
    holes_scale: float = 1.0
    random_hole_fraction: float = 0.005  # (ours)
    low_texture_fraction: float = 0.02  # (ours)
    low_texture_length_px: float = 160.0  # blob scale, 848-wide px (ours)
    range_on: bool = True
    range_scale: float = 1.0  # multiplies the datasheet min-Z
    far_z_m: float = 1.0  # (ours: twice the 0.5 m ideal range)
    quantise_on: bool = True
    quantise_scale: float = 1.0  # multiplies the depth unit
    depth_unit_m: float = D405_DEPTH_UNIT_M  # 0.1 mm, D405 default depth scale

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name.endswith("_on"):
                require(isinstance(value, bool), f"{f.name} must be a bool, got {value!r}")
            else:
                ok = isinstance(value, int | float) and not isinstance(value, bool)
                require(ok and math.isfinite(value) and value >= 0, f"{f.name} must be >= 0")
        for name in ("baseline_m", "correlated_length_px", "low_texture_length_px", "far_z_m"):
            require(getattr(self, name) > 0, f"{name} must be > 0")
        require(self.flying_probability <= 1, "flying_probability must be <= 1")
        require(self.depth_unit_m > 0, "depth_unit_m must be > 0")


def _ideal() -> DepthNoiseConfig:
    off = {f.name: False for f in fields(DepthNoiseConfig) if f.name.endswith("_on")}
    return DepthNoiseConfig(**off)


# "d405-no-systematic": the d405 model without the per-episode calibration error, for
# ablations (what limits the final error: see docs/fusion.md).
NOISE_PRESETS: MappingProxyType[str, DepthNoiseConfig] = MappingProxyType(
    {
        "ideal": _ideal(),
        "d405": DepthNoiseConfig(),
        "d405-no-systematic": DepthNoiseConfig(systematic_on=False),
    }
)


@dataclass(frozen=True)
class DepthEpisodeError:
    """Per-episode stereo calibration error, in 848-wide disparity pixels.

    The disparity error at pixel ``(u, v)`` is ``bias_px + tilt_x * du + tilt_y * dv`` with
    ``du, dv`` the offsets from the principal point in 848-wide pixels.
    """

    bias_px: float = 0.0
    tilt_x_px_per_px: float = 0.0
    tilt_y_px_per_px: float = 0.0


def sample_episode_error(config: DepthNoiseConfig, rng: np.random.Generator) -> DepthEpisodeError:
    """Draw the systematic error of one episode (three draws, whatever the config)."""
    z = rng.standard_normal(3)
    s = config.systematic_scale if config.systematic_on else 0.0
    tilt = s * config.tilt_sigma_px_per_px
    return DepthEpisodeError(s * config.bias_sigma_px * z[0], tilt * z[1], tilt * z[2])


@dataclass(frozen=True)
class _Taps:
    """Linear interpolation from ``cells + 1`` nodes onto ``n`` pixels: node ``j`` and
    ``j + 1`` with weights ``w0`` and ``w1``."""

    j: NDArray[np.intp]
    w0: NDArray[np.float32]
    w1: NDArray[np.float32]

    @classmethod
    def make(cls, n_px: int, cells: int) -> _Taps:
        t = np.arange(n_px) * (cells / max(n_px - 1, 1))
        j = np.minimum(np.floor(t).astype(np.intp), cells - 1)
        w1 = (t - j).astype(np.float32)
        return cls(j, 1.0 - w1, w1)


@dataclass(frozen=True)
class _Grid:
    """A coarse node grid and its bilinear taps onto the image (rows ``y``, columns ``x``)."""

    shape: tuple[int, int]
    y: _Taps
    x: _Taps

    def field(self, rng: np.random.Generator) -> NDArray[np.float32]:
        """I.i.d. N(0, 1) nodes bilinearly upsampled to ``(H, W)``.

        Two-tap gathers, not a matrix product: OpenBLAS threads a (240 x 15) @ (15 x 424)
        product and, on a loaded machine, that took 5-30 ms instead of 0.05 ms (measured)."""
        nodes = rng.standard_normal(self.shape, dtype=np.float32)
        x, y = self.x, self.y
        rows = nodes[:, x.j] * x.w0 + nodes[:, x.j + 1] * x.w1  # (ny, W), small
        out = rows[y.j]
        out *= y.w0[:, None]
        out += rows[y.j + 1] * y.w1[:, None]
        return out

    def inv_std(self) -> NDArray[np.float32]:
        """Per-pixel 1 / std of :meth:`field` (bilinear mixing lowers it between nodes)."""
        vy = self.y.w0**2 + self.y.w1**2
        vx = self.x.w0**2 + self.x.w1**2
        return (1.0 / np.sqrt(vy[:, None] * vx[None, :])).astype(np.float32)


@dataclass(frozen=True)
class _Tables:
    corr: _Grid
    tex: _Grid
    tex_inv_std: NDArray[np.float32]  # makes the low-texture field unit variance per pixel
    min_z_m: float


@functools.lru_cache(maxsize=16)
def _tables(intr: Intrinsics, corr_len_px: float, tex_len_px: float) -> _Tables:
    """Per-camera precomputation (cached): interpolation taps and the min-Z."""
    s = _to_848(intr)

    def grid(length_px: float) -> _Grid:
        cw = max(1, math.ceil(intr.width * s / length_px))
        ch = max(1, math.ceil(intr.height * s / length_px))
        return _Grid((ch + 1, cw + 1), _Taps.make(intr.height, ch), _Taps.make(intr.width, cw))

    tex = grid(tex_len_px)
    return _Tables(grid(corr_len_px), tex, tex.inv_std(), d405_min_z_m(round(_REF_W / s)))


def _check_frame(depth_m: Any, intr: Intrinsics) -> None:
    if not isinstance(depth_m, np.ndarray) or depth_m.ndim != 2:
        raise PerceptionError("depth_m must be a 2-D numpy array (H, W) [m]")
    if not np.issubdtype(depth_m.dtype, np.floating):
        raise PerceptionError(f"depth_m must be float metres, got dtype {depth_m.dtype}")
    if depth_m.shape != intr.shape:
        raise PerceptionError(f"depth shape {depth_m.shape} != intrinsics {intr.shape}")


def apply_depth_noise(
    depth_m: NDArray[np.floating],
    intrinsics: Intrinsics,
    config: DepthNoiseConfig,
    rng: np.random.Generator,
    episode_state: DepthEpisodeError | None = None,
) -> NDArray[np.floating]:
    """A noisy copy of a true planar-z depth frame ``(H, W)`` [m]; 0 / NaN / inf = no data.

    Returns the same float dtype (float32 from the renderer is the fast path), 0 = no data.
    ``episode_state`` is this episode's :class:`DepthEpisodeError` (``None``: no systematic).
    """
    _check_frame(depth_m, intrinsics)
    dtype = np.float32 if depth_m.dtype == np.float32 else np.float64
    z = np.array(depth_m, dtype=dtype)
    valid = np.isfinite(z) & (z > 0)
    z[~valid] = 0.0
    c = config
    tab = _tables(intrinsics, c.correlated_length_px, c.low_texture_length_px)
    if c.flying_on and c.flying_scale > 0:
        _flying_pixels(z, valid, min(1.0, c.flying_probability * c.flying_scale), c, rng)
    k = _inverse_depth_error(tab, intrinsics, c, rng, episode_state)
    if k is not None:
        den = z * k
        den += 1.0
        np.maximum(den, 0.1, out=den)  # only absurd scales get here: caps Z' at 10 Z
        z /= den  # 1/Z' = 1/Z + k
        z[~valid] = 0.0
    if c.range_on:
        z[(z < tab.min_z_m * c.range_scale) | (z > c.far_z_m)] = 0.0
    if c.holes_on and c.holes_scale > 0:
        _holes(z, tab, c, rng)
    if c.quantise_on and c.quantise_scale > 0:
        unit = c.depth_unit_m * c.quantise_scale
        np.rint(z * (1.0 / unit), out=z)
        z *= unit
    return z


def _inverse_depth_error(tab, intr, c, rng, episode) -> NDArray[np.float32] | None:
    """Sum of the disparity-error terms as inverse depth [1/m], or None if all are off."""
    px_to_k = 1.0 / (intr.fx * _to_848(intr) * c.baseline_m)  # 848-wide px -> 1/m
    k: Any = None
    if c.axial_on and c.axial_scale > 0:
        bank = _normal_bank()
        n = intr.width * intr.height
        start = int(rng.integers(0, bank.size - n))
        k = bank[start : start + n].reshape(intr.shape) * np.float32(
            c.subpixel_px * c.axial_scale * px_to_k
        )
    if c.correlated_on and c.correlated_scale > 0:
        corr = tab.corr.field(rng)
        corr *= np.float32(c.correlated_sigma_px * c.correlated_scale * px_to_k)
        k = corr if k is None else k + corr
    if episode is not None and c.systematic_on and episode != DepthEpisodeError():
        sys_k = _systematic_k(episode, intr, c.baseline_m)
        k = sys_k.copy() if k is None else k + sys_k
    return k


@functools.lru_cache(maxsize=1)
def _normal_bank() -> NDArray[np.float32]:
    """2^21 fixed N(0, 1) draws; each frame takes a window at an offset drawn from ``rng``.

    Drawing ~1e5 normals costs ~1 ms, half the frame budget; a window of a fixed bank costs
    ~0.01 ms and is, within a frame, as i.i.d. as fresh draws (the bank is seeded, not
    global, so frames stay reproducible from the env's seed).
    """
    return np.random.default_rng(405).standard_normal(1 << 21, dtype=np.float32)


@functools.lru_cache(maxsize=8)
def _systematic_k(episode: DepthEpisodeError, intr: Intrinsics, baseline_m: float):
    """The episode's calibration error field as inverse depth [1/m] (cached per episode)."""
    s = _to_848(intr)
    du = (np.arange(intr.width) - intr.cx) * s
    dv = (np.arange(intr.height) - intr.cy) * s
    e_px = episode.bias_px + episode.tilt_x_px_per_px * du[None, :]
    e_px = e_px + episode.tilt_y_px_per_px * dv[:, None]
    field = (e_px / (intr.fx * s * baseline_m)).astype(np.float32)
    field.flags.writeable = False
    return field


def _flying_pixels(z, valid, prob: float, c: DepthNoiseConfig, rng) -> None:
    """Replace pixels at depth edges by mixtures of the two sides (horizontal and vertical)."""
    z0 = z.copy()
    for axis in (1, 0):
        a = z0 if axis == 1 else z0.T
        va = valid if axis == 1 else valid.T
        near, far = a[:, :-1], a[:, 1:]
        edge = (
            va[:, :-1]
            & va[:, 1:]
            & (np.abs(near - far) > c.flying_edge_rel * np.minimum(near, far))
        )
        idx = np.flatnonzero(edge)
        idx = idx[rng.random(idx.size) < prob]
        if idx.size == 0:
            continue
        rows, cols = np.divmod(idx, a.shape[1] - 1)
        mix = rng.random(idx.size).astype(z.dtype)
        value = mix * near[rows, cols] + (1 - mix) * far[rows, cols]
        cols = cols + (rng.random(idx.size) < 0.5)
        out = z if axis == 1 else z.T
        out[rows, cols] = value


def _holes(z, tab: _Tables, c: DepthNoiseConfig, rng) -> None:
    """Zero i.i.d. random pixels and a smooth low-texture mask."""
    p = min(1.0, c.random_hole_fraction * c.holes_scale)
    if p > 0:
        n = rng.binomial(z.size, p)
        z.reshape(-1)[rng.integers(0, z.size, n)] = 0.0
    frac = min(1.0, c.low_texture_fraction * c.holes_scale)
    if frac >= 1.0:
        z[:] = 0.0
    elif frac > 0:
        field = tab.tex.field(rng)
        field *= tab.tex_inv_std
        z[field > NormalDist().inv_cdf(1.0 - frac)] = 0.0


def correlated_weights(
    intrinsics: Intrinsics, config: DepthNoiseConfig
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """The correlated term's bilinear weights: ``(Wy (H, ny), Wx (W, nx))`` with the field
    ``Wy @ nodes @ Wx.T`` for i.i.d. N(0, 1) nodes (what ``inspect-env calibrate depth`` needs
    to invert the term's variance over a block of pixels)."""
    grid = _tables(intrinsics, config.correlated_length_px, config.low_texture_length_px).corr

    def dense(taps: _Taps, n_nodes: int) -> NDArray[np.float32]:
        W = np.zeros((taps.j.size, n_nodes), dtype=np.float32)
        rows = np.arange(taps.j.size)
        W[rows, taps.j] = taps.w0
        W[rows, taps.j + 1] += taps.w1
        return W

    return dense(grid.y, grid.shape[0]), dense(grid.x, grid.shape[1])


def apply_depth_noise_batch(
    depth_m: NDArray[np.floating],
    intrinsics: Intrinsics,
    configs: list[DepthNoiseConfig],
    rngs: list[np.random.Generator],
    episode_states: list[DepthEpisodeError | None],
) -> NDArray[np.floating]:
    """:func:`apply_depth_noise` over a batch ``(N, H, W)`` of frames of one camera, frame i
    with its own ``configs[i]``, ``rngs[i]`` and ``episode_states[i]``: the same values, bit for
    bit, as N calls (each generator draws what its own call would, in the same order; the
    arithmetic is the same elementwise float32 / float64 operations). The draws are per frame
    (a loop over N); the error arithmetic, the range cut and the quantisation run once over the
    batch, and the flying pixels and holes (per-frame index draws) per frame where switched on.
    """
    if not isinstance(depth_m, np.ndarray) or depth_m.ndim != 3:
        raise PerceptionError("depth_m must be a 3-D numpy array (N, H, W) [m]")
    n = depth_m.shape[0]
    if not (len(configs) == len(rngs) == len(episode_states) == n):
        raise PerceptionError(f"need one config, generator and episode error per frame ({n})")
    for frame in depth_m[:1]:
        _check_frame(frame, intrinsics)
    dtype = np.float32 if depth_m.dtype == np.float32 else np.float64
    z = np.array(depth_m, dtype=dtype)
    valid = np.isfinite(z) & (z > 0)
    z[~valid] = 0.0
    H, W = intrinsics.shape
    k = np.zeros((n, H, W), dtype=np.float32)  # adding a term that is off adds an exact 0
    corr_nodes: list[NDArray[np.float32] | None] = [None] * n
    axial_s, corr_s = np.zeros((n, 1, 1), np.float32), np.zeros((n, 1, 1), np.float32)
    by_length: dict[tuple[float, float], _Tables] = {}
    tabs = []
    for c in configs:
        key = (c.correlated_length_px, c.low_texture_length_px)
        if key not in by_length:
            by_length[key] = _tables(intrinsics, *key)
        tabs.append(by_length[key])
    for i, (c, rng) in enumerate(zip(configs, rngs, strict=True)):
        if c.flying_on and c.flying_scale > 0:
            _flying_pixels(z[i], valid[i], min(1.0, c.flying_probability * c.flying_scale), c, rng)
        px_to_k = 1.0 / (intrinsics.fx * _to_848(intrinsics) * c.baseline_m)
        if c.axial_on and c.axial_scale > 0:
            bank = _normal_bank()
            start = int(rng.integers(0, bank.size - H * W))
            k[i] = bank[start : start + H * W].reshape(H, W)
            axial_s[i] = c.subpixel_px * c.axial_scale * px_to_k
        if c.correlated_on and c.correlated_scale > 0:
            corr_nodes[i] = rng.standard_normal(tabs[i].corr.shape, dtype=np.float32)
            corr_s[i] = c.correlated_sigma_px * c.correlated_scale * px_to_k
    k *= axial_s
    k += _fields_batch(tabs, corr_nodes, corr_s, (H, W))
    k += _systematic_k_batch(configs, episode_states, intrinsics)
    den = z * k
    den += 1.0
    np.maximum(den, 0.1, out=den)
    z /= den
    z[~valid] = 0.0
    lo = np.array([t.min_z_m * c.range_scale for t, c in zip(tabs, configs, strict=True)])
    far = np.array([c.far_z_m if c.range_on else np.inf for c in configs])
    lo[[not c.range_on for c in configs]] = -np.inf
    z[(z < lo[:, None, None].astype(dtype)) | (z > far[:, None, None].astype(dtype))] = 0.0
    for i, (c, rng) in enumerate(zip(configs, rngs, strict=True)):
        if c.holes_on and c.holes_scale > 0:
            _holes(z[i], tabs[i], c, rng)
        if c.quantise_on and c.quantise_scale > 0:  # after the frame's holes, as there
            unit = c.depth_unit_m * c.quantise_scale
            np.rint(z[i] * (1.0 / unit), out=z[i])
            z[i] *= unit
    return z


def _fields_batch(
    tabs: list[_Tables],
    nodes: list[NDArray[np.float32] | None],
    scale: NDArray[np.float32],
    shape: tuple[int, int],
) -> NDArray[np.float32]:
    """The correlated term of each frame (``_Grid.field`` of its drawn nodes, times its
    scale; 0 where none was drawn), upsampled in one pass where the frames share a grid."""
    n = len(nodes)
    out = np.zeros((n, *shape), dtype=np.float32)
    drawn = [i for i in range(n) if nodes[i] is not None]
    if not drawn:
        return out
    grid = tabs[drawn[0]].corr
    if all(tabs[i].corr is grid for i in drawn):
        x, y = grid.x, grid.y
        stack = np.stack([nodes[i] for i in drawn])
        rows = stack[:, :, x.j] * x.w0 + stack[:, :, x.j + 1] * x.w1
        field = rows[:, y.j]
        field *= y.w0[:, None]
        field += rows[:, y.j + 1] * y.w1[:, None]
        field *= scale[drawn]
        out[drawn] = field
        return out
    for i in drawn:  # frames with different correlation lengths: one grid each
        g = tabs[i].corr
        rows = nodes[i][:, g.x.j] * g.x.w0 + nodes[i][:, g.x.j + 1] * g.x.w1
        field = rows[g.y.j]
        field *= g.y.w0[:, None]
        field += rows[g.y.j + 1] * g.y.w1[:, None]
        out[i] = field * scale[i]
    return out


def _systematic_k_batch(
    configs: list[DepthNoiseConfig],
    episodes: list[DepthEpisodeError | None],
    intr: Intrinsics,
) -> NDArray[np.float32]:
    """:func:`_systematic_k` of each frame ``(N, H, W)`` (0 where the term is off), the same
    elementwise arithmetic over the batch (no per-episode cache: a batch of envs holds more
    episodes than that cache)."""
    n = len(configs)
    terms = np.zeros((n, 3))  # bias, tilt x, tilt y [848-wide px]
    scale = np.ones(n)  # fx * s * baseline
    s = _to_848(intr)
    for i, (c, episode) in enumerate(zip(configs, episodes, strict=True)):
        if episode is not None and c.systematic_on and episode != DepthEpisodeError():
            terms[i] = (episode.bias_px, episode.tilt_x_px_per_px, episode.tilt_y_px_per_px)
            scale[i] = intr.fx * s * c.baseline_m
    du = (np.arange(intr.width) - intr.cx) * s
    dv = (np.arange(intr.height) - intr.cy) * s
    e_px = terms[:, 0, None, None] + terms[:, 1, None, None] * du[None, None, :]
    e_px = e_px + terms[:, 2, None, None] * dv[None, :, None]
    return (e_px / scale[:, None, None]).astype(np.float32)
