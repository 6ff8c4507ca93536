"""A cartoon hair mass as a shell over any head (issue 14): geometry, coverage and texture.

The shell is a height field over directions from the head's centre: a grid of azimuths
``theta`` (0 = forward, +x = the subject's left) and elevations ``phi`` (+90 deg = up).  Along
each direction:

- **the floor** ``r_min``: the largest distance of the skin from the centre in that direction
  over the rest head *and every expression shape* (each triangle's furthest corner, over every
  cell its directions sweep), plus ``CLEARANCE_M``: the hair never dips into the skin, in any
  expression the rig has;
- **the thickness** from the photo: above the head the hair region's height over the floor's
  projected top, at the sides its width beyond the floor's projected outline at the same image
  row (so the front outline follows the hair region's), at least ``MIN_THICKNESS_M``;
- **coverage**: directions that face the camera are hair where the hair region is at their
  projection (a fringe, a parting, a receding hairline) and never within ``BROW_CLEARANCE_M`` of
  the brows; the others (sides, back, top) are hair down to the region's lowest row beside the
  face on their side (short hair: the nape at least; long hair: down to the shoulders at most);
- **long hair hangs**: when the region reaches below the chin, the shell's horizontal radius
  towards the back never shrinks below the skull's widest (a curtain falling straight down
  rather than hugging the neck; the sides keep the photo's outline), and the hair ends where
  the body first stands out of that curtain below the ears (it does not drape the shoulders);
- **the rim** tapers to the floor over ``TAPER_CELLS`` grid cells, so the hair meets the skin
  with no gap, and its nodes sit on a smooth outline (:func:`smooth_rim`), not the cells' steps.

The mesh is the covered grid cells (two triangles each, outward facing), its uv the grid, its
texture the hair colour with a soft vertical gradient, a highlight band and strand lines.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from toonface.fit.coarse import project_orthographic
from toonface.fit.hair import HairRegion
from toonface.geom.ramps import smoothstep
from toonface.types import Hair, Pose

N_THETA, N_PHI = 144, 96
PHI_MIN_DEG = -80.0
ENVELOPE_CELLS = 5           # the floor's smooth envelope: a max filter this wide, then a gaussian
CLEARANCE_M = 0.004          # the shell's floor above the furthest skin in any expression
BROW_CLEARANCE_M = 0.006     # a fringe stops this far above the brows' top (the floor has the brow raises)
MIN_THICKNESS_M = 0.008
FRINGE_THICKNESS_M = 0.012   # hair towards the camera (the photo cannot show its depth)
BACK_SHARE = 0.8             # the back's thickness: this share of the sides' mean
MAX_THICKNESS_M = 0.07
HEM_TOLERANCE_M = 0.015      # long hair stops where the body stands this far out of its curtain
TAPER_CELLS = 3.0            # the rim's fade from the floor to the full thickness
FACING_IMAGE = 0.3           # directions facing the camera more than this take the image's word
TEXTURE_SIZE = (256, 256)
RIM_SIGMA_CELLS = 1.5        # the rim follows the coverage blurred this much (no cell staircase)
RIM_MAX_STEP = 0.9           # cells a rim node may move towards that outline


@dataclass(frozen=True)
class HeadFrame:
    """What the shell needs to know of the head it sits on (model frame, metres).

    centre : (3,) the point the directions start from (inside the skull, about the ears' middle).
    skin : (n, 3) rest skin vertices the hair must stay outside, skin_faces (f, 3) their triangles.
    shapes : (k, n, 3) displacements of the skin (expression shapes; may be empty).
    brow_top_y : the brows' top height, brow_half_width : their outer ends' distance from the
        centre's x (a fringe keeps clear of the brows between them); ear_bottom_y : the back's hair
        reaches at least this low (the nape); chin_y : a hair region reaching below this is long
        hair (it hangs as a curtain).
    floor_y : no hair below this height (the shoulders).
    """

    centre: np.ndarray
    skin: np.ndarray
    skin_faces: np.ndarray
    shapes: np.ndarray
    brow_top_y: float
    brow_half_width: float
    ear_bottom_y: float
    floor_y: float
    chin_y: float


def grid() -> tuple[np.ndarray, np.ndarray]:
    """(N_PHI, N_THETA + 1) elevation and azimuth of the grid nodes (radians; the last column
    repeats the first at +pi, the texture's seam)."""
    theta = np.linspace(-np.pi, np.pi, N_THETA + 1)
    phi = np.radians(np.linspace(PHI_MIN_DEG, 90.0, N_PHI))
    return np.meshgrid(phi, theta, indexing="ij")


def directions(phi: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """(..., 3) unit vectors for elevation ``phi`` and azimuth ``theta`` (0 = +z, pi/2 = +x)."""
    c = np.cos(phi)
    return np.stack([c * np.sin(theta), np.sin(phi), c * np.cos(theta)], axis=-1)


def _cell_of(points: np.ndarray, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each point's grid position: continuous row (elevation) and column (azimuth, 0..N_THETA,
    periodic) and its distance from the centre."""
    d = points - centre
    r = np.sqrt(np.einsum("...k,...k->...", d, d))
    phi = np.arcsin(np.clip(d[..., 1] / np.maximum(r, 1e-12), -1.0, 1.0))
    theta = np.arctan2(d[..., 0], d[..., 2])
    step_phi = np.radians(90.0 - PHI_MIN_DEG) / (N_PHI - 1)
    row = (phi - np.radians(PHI_MIN_DEG)) / step_phi
    col = (theta + np.pi) / (2 * np.pi) * N_THETA
    return row, col, r


def _triangle_samples(vertices: np.ndarray, faces: np.ndarray, level: int = 2) -> np.ndarray:
    """(f * s, 3) points spread over each triangle (a barycentric grid of ``level`` steps)."""
    bary = np.array([(i, j, level - i - j) for i in range(level + 1) for j in range(level + 1 - i)], float) / level
    return np.einsum("sk,fkd->fsd", bary, vertices[faces]).reshape(-1, 3)


def _wrap_filter(values: np.ndarray, size: int) -> np.ndarray:
    """A (size x size) maximum filter on a (N_PHI, N_THETA) grid, periodic in theta."""
    return ndimage.maximum_filter(values, size=size, mode=("nearest", "wrap"))


def _unwrap(col: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Columns ``col`` moved by whole turns to lie within half a turn of ``ref``."""
    return ref + ((col - ref + 0.5 * N_THETA) % N_THETA) - 0.5 * N_THETA


def skin_floor(head: HeadFrame) -> np.ndarray:
    """(N_PHI, N_THETA) the shell's floor: the furthest skin in each direction over the rest
    head and every shape, plus ``CLEARANCE_M``.

    Conservative and exact about triangles: a triangle's furthest point from the centre is one
    of its corners (distance is convex), so each triangle writes the largest distance any of its
    corners reaches in any pose into every grid cell of the directions its corners sweep over
    the poses (the cells' box, one cell wider each way for the arcs between corners)."""
    poses = np.concatenate([head.skin[None], head.skin[None] + head.shapes]) if len(head.shapes) \
        else head.skin[None]
    row, col, r = _cell_of(poses, head.centre)
    rest_col = col[0]
    dcol = _unwrap(col, rest_col[None]) - rest_col[None]
    v_row_lo, v_row_hi, v_r = row.min(axis=0), row.max(axis=0), r.max(axis=0)
    v_col_lo, v_col_hi = dcol.min(axis=0), dcol.max(axis=0)
    f = head.skin_faces
    ref = rest_col[f[:, 0]]
    corner = _unwrap(rest_col[f], ref[:, None])
    col_lo = np.floor((corner + v_col_lo[f]).min(axis=1)).astype(np.int64) - 1
    col_hi = np.ceil((corner + v_col_hi[f]).max(axis=1)).astype(np.int64) + 1
    row_lo = np.clip(np.floor(v_row_lo[f].min(axis=1)).astype(np.int64) - 1, 0, N_PHI - 1)
    row_hi = np.clip(np.ceil(v_row_hi[f].max(axis=1)).astype(np.int64) + 1, 0, N_PHI - 1)
    radius = v_r[f].max(axis=1)
    floor = np.zeros((N_PHI, N_THETA))
    wide = (col_hi - col_lo) >= N_THETA // 4          # about a pole: every azimuth beyond its rows
    for k in np.flatnonzero(wide):
        rows = slice(row_lo[k], None) if row_hi[k] >= N_PHI // 2 else slice(0, row_hi[k] + 1)
        floor[rows] = np.maximum(floor[rows], radius[k])
    keep = ~wide
    col_lo, col_hi, row_lo, row_hi, radius = col_lo[keep], col_hi[keep], row_lo[keep], row_hi[keep], radius[keep]
    for dr in range(int((row_hi - row_lo).max(initial=-1)) + 1):
        for dc in range(int((col_hi - col_lo).max(initial=-1)) + 1):
            on = (row_lo + dr <= row_hi) & (col_lo + dc <= col_hi)
            np.maximum.at(floor, (row_lo[on] + dr, (col_lo[on] + dc) % N_THETA), radius[on])
    empty = floor <= 0
    while empty.any() and (floor > 0).any():   # directions no skin reaches: their neighbours' value
        floor = np.where(empty, _wrap_filter(floor, 3), floor)
        empty = floor <= 0
    # a smooth upper envelope (the boxes make steps that show as terraces in the hair)
    smooth = ndimage.gaussian_filter(_wrap_filter(floor, ENVELOPE_CELLS), ENVELOPE_CELLS / 4.0, mode=("nearest", "wrap"))
    return np.maximum(smooth, floor) + CLEARANCE_M


def _model_y_of_row(pose: Pose, centre: np.ndarray, row: float) -> float:
    """The model height whose projection (at the centre's depth and column) is image ``row``."""
    cam = pose.to_camera(centre[None])[0]
    return float(pose.to_model(np.array([[cam[0], -row, cam[2]]]))[0, 1])


def _row_extents(points_px: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Leftmost and rightmost column of ``points_px`` (k, 2) in each image row of ``rows``
    (NaN where none), gathered over a 3-row window."""
    lo = np.full(len(rows), np.nan)
    hi = np.full(len(rows), np.nan)
    r = np.round(points_px[:, 1]).astype(np.int64)
    for shift in (-1, 0, 1):
        idx = np.searchsorted(rows, r + shift)
        ok = (idx < len(rows)) & (rows[np.minimum(idx, len(rows) - 1)] == r + shift)
        i, x = idx[ok], points_px[ok, 0]
        tmp_lo = np.full(len(rows), np.inf)
        tmp_hi = np.full(len(rows), -np.inf)
        np.minimum.at(tmp_lo, i, x)
        np.maximum.at(tmp_hi, i, x)
        lo = np.fmin(lo, np.where(np.isfinite(tmp_lo), tmp_lo, np.nan))
        hi = np.fmax(hi, np.where(np.isfinite(tmp_hi), tmp_hi, np.nan))
    return lo, hi


def thickness_profiles(floor_points: np.ndarray, pose: Pose, region: HairRegion) -> tuple[float, np.ndarray, np.ndarray]:
    """From the photo: the hair's thickness over the floor's top (metres), and at each image row
    its width beyond the floor's outline on the image's left and right (metres, (h,) arrays, NaN
    where the row has no hair or no floor).  ``floor_points`` (..., 3): the floor surface."""
    floor_px = project_orthographic(pose, floor_points.reshape(-1, 3))
    top_px = float(floor_px[:, 1].min())
    top = np.clip((top_px - region.top_px) / pose.scale, MIN_THICKNESS_M, MAX_THICKNESS_M)
    h = region.mask.shape[0]
    rows = np.arange(h)
    s_lo, s_hi = _row_extents(floor_px, rows)
    has = region.mask.any(axis=1)
    cols = np.arange(region.mask.shape[1])
    h_lo = np.where(has, np.where(region.mask, cols, np.inf).min(axis=1), np.nan)
    h_hi = np.where(has, np.where(region.mask, cols, -np.inf).max(axis=1), np.nan)
    left = (s_lo - h_lo) / pose.scale
    right = (h_hi - s_hi) / pose.scale
    return float(top), left, right


def coverage(head: HeadFrame, pose: Pose, region: HairRegion, points: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """(N_PHI, N_THETA) bool: which directions carry hair (module docstring, "coverage")."""
    facing = (dirs @ pose.rotation.T)[..., 2]
    px = project_orthographic(pose, points.reshape(-1, 3)).reshape(points.shape[:-1] + (2,))
    h, w = region.mask.shape
    x = np.clip(np.round(px[..., 0]).astype(np.int64), 0, w - 1)
    y = np.clip(np.round(px[..., 1]).astype(np.int64), 0, h - 1)
    inside = (px[..., 0] >= 0) & (px[..., 0] < w) & (px[..., 1] >= 0) & (px[..., 1] < h)
    seen = region.mask[y, x] & inside
    # the lowest hair beside the face on each side of the image, as a model height
    bottoms = [_model_y_of_row(pose, head.centre, b) for b in region.bottom_px]
    bottoms = [min(b, head.ear_bottom_y) for b in bottoms]
    # the image's left is the subject's right (-x) for a face towards the camera; the two sides'
    # hems blend across the back (a hard switch left a step, and a flap, where they meet)
    image_x_of_dir = (dirs @ pose.rotation.T)[..., 0]
    across = smoothstep(0.5 + 0.5 * image_x_of_dir / np.maximum(np.linalg.norm(dirs[..., [0, 2]], axis=-1), 1e-9))
    bottom = (1.0 - across) * bottoms[0] + across * bottoms[1]
    back = points[..., 1] >= np.maximum(bottom, head.floor_y)
    cover = np.where(facing > FACING_IMAGE, seen, back)
    cover &= points[..., 1] >= head.floor_y
    over_brows = np.abs(points[..., 0] - head.centre[0]) < head.brow_half_width
    cover &= ~((facing > FACING_IMAGE) & over_brows & (points[..., 1] < head.brow_top_y + BROW_CLEARANCE_M))
    smooth = ndimage.gaussian_filter(cover.astype(float), 1.0, mode=("nearest", "wrap")) > 0.5
    labels, n = ndimage.label(smooth)
    if n > 1:   # one mass: the component under the crown
        sizes = ndimage.sum(smooth, labels, np.arange(1, n + 1))
        crown = labels[-1][labels[-1] > 0]
        keep = int(np.bincount(crown).argmax()) if len(crown) else int(np.argmax(sizes)) + 1
        smooth = labels == keep
    # no holes in the mass (a dark patch in the photo's hair): fill what the bare rows cannot reach
    wrapped = np.pad(smooth, ((0, 0), (N_THETA, N_THETA)), mode="wrap")
    filled = ndimage.binary_fill_holes(wrapped)[:, N_THETA:2 * N_THETA]
    return filled


def _interp_rows(profile: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``profile`` (h,) with NaNs filled from the nearest known row, sampled at float ``rows``."""
    known = np.flatnonzero(np.isfinite(profile))
    if not len(known):
        return np.zeros_like(rows, dtype=float)
    filled = np.interp(np.arange(len(profile)), known, profile[known])
    return np.interp(rows, np.arange(len(profile)), filled)


def level_hem(radius: np.ndarray, cover: np.ndarray, floor: np.ndarray, phi: np.ndarray,
              head: HeadFrame) -> tuple[np.ndarray, np.ndarray]:
    """Long hair's lower edge as one level line at ``head.floor_y``: the hanging shell is cut
    where it passes below that height, and each column's first row under its cut is pulled
    along its own direction up onto the line (kept only where that stays on the floor), so the
    hem is level instead of the grid's steps."""
    y = head.centre[1] + radius * np.sin(phi)
    cover = cover & (y >= head.floor_y)
    sin = np.sin(phi)
    snapped = (head.floor_y - head.centre[1]) / np.where(sin < -1e-3, sin, -1e-3)
    under = np.zeros_like(cover)
    under[:-1] = ~cover[:-1] & cover[1:] & (y[:-1] < head.floor_y) & (sin[:-1] < -1e-3)
    under &= snapped >= floor
    radius = np.where(under, snapped, radius)
    return radius, cover | under


def hair_radii(head: HeadFrame, pose: Pose, region: HairRegion) -> tuple[np.ndarray, np.ndarray]:
    """(N_PHI, N_THETA + 1) the shell's distance from the centre and its bool coverage."""
    phi, theta = grid()
    dirs = directions(phi[:, :-1], theta[:, :-1])
    floor = skin_floor(head)
    floor_points = head.centre + dirs * floor[..., None]
    top, left, right = thickness_profiles(floor_points[dirs[..., 1] > -0.5], pose, region)
    points0 = floor_points
    rows = project_orthographic(pose, points0.reshape(-1, 3))[:, 1].reshape(floor.shape)
    image_x = (dirs @ pose.rotation.T)[..., 0]
    side = np.where(image_x < 0, _interp_rows(left, rows), _interp_rows(right, rows))
    both = 0.5 * (_interp_rows(left, rows) + _interp_rows(right, rows))
    lateral = np.abs(image_x) / np.maximum(np.linalg.norm(dirs[..., [0, 2]], axis=-1), 1e-9)
    forward = np.clip((dirs @ pose.rotation.T)[..., 2] / np.maximum(np.linalg.norm(dirs[..., [0, 2]], axis=-1), 1e-9),
                      -1.0, 1.0)
    # the sides as the photo shows them; the front a fringe's thickness, the back a share of the sides'
    away = lateral * np.nan_to_num(side) + (1 - lateral) * np.where(
        forward > 0, FRINGE_THICKNESS_M, BACK_SHARE * np.nan_to_num(both))
    up = np.clip(dirs[..., 1], 0.0, 1.0) ** 2
    t = np.clip(up * top + (1 - up) * away, MIN_THICKNESS_M, MAX_THICKNESS_M)
    t = ndimage.gaussian_filter(t, 1.5, mode=("nearest", "wrap"))
    # coverage is judged on the floor (the skin): a thick side must not reach over the face
    cover = coverage(head, pose, region, head.centre + dirs * floor[..., None], dirs)
    inside = ndimage.distance_transform_edt(np.pad(cover, ((0, 0), (N_THETA, N_THETA)), mode="wrap"))
    inside = inside[:, N_THETA:2 * N_THETA]
    taper = smoothstep(inside / TAPER_CELLS)
    radius = floor + t * taper
    lowest = min(_model_y_of_row(pose, head.centre, b) for b in region.bottom_px)
    if lowest < head.chin_y:
        # long hair: below the skull's widest level the horizontal radius never shrinks (a curtain)
        rho = radius * np.cos(phi[:, :-1])
        lo, hi = np.searchsorted(phi[:, 0], [np.radians(-25.0), 0.35])
        widest = int(lo + np.argmax(np.median(rho[lo:hi + 1], axis=1)))
        curtain = np.zeros_like(rho)
        curtain[: widest + 1] = rho[widest] / np.maximum(np.cos(phi[: widest + 1, :-1]), 0.2)
        # it ends where the body first stands out of it below the ears (the shoulders)
        y = head.centre[1] + curtain * np.sin(phi[:, :-1])
        hit = (curtain > 0) & (y < head.ear_bottom_y) & (floor > curtain + HEM_TOLERANCE_M)
        hit = np.maximum.accumulate(hit[::-1], axis=0)[::-1]
        cover = cover & ~hit
        # towards the back, which the photo does not show; the sides keep the photo's outline
        back = np.clip(-forward, 0.0, 1.0)
        radius = radius + back * np.maximum(curtain - radius, 0.0)
        radius, cover = level_hem(radius, cover, floor, phi[:, :-1], head)
    radius = np.concatenate([radius, radius[:, :1]], axis=1)
    cover = np.concatenate([cover, cover[:, :1]], axis=1)
    return radius, cover


def hair_texture(colour: np.ndarray, size: tuple[int, int] = TEXTURE_SIZE) -> np.ndarray:
    """(h, w, 3) uint8: the hair colour, lighter towards the crown, darker at the tips, a soft
    highlight band and fine strand lines along the elevation (v runs down from the crown)."""
    h, w = size
    v = np.linspace(0.0, 1.0, h)[:, None]         # 0 at the crown, 1 at the lowest elevation
    u = np.linspace(0.0, 1.0, w)[None, :]
    rng = np.random.default_rng(7)
    phase = rng.uniform(0, 2 * np.pi, 4)
    strands = 0.5 + 0.5 * np.sin(2 * np.pi * 48 * u + 2.0 * np.sin(2 * np.pi * 3 * u + phase[0]) + 6 * v)
    strands = 0.5 * strands + 0.5 * (0.5 + 0.5 * np.sin(2 * np.pi * 83 * u + phase[1] + 3 * v))
    gradient = 1.12 - 0.3 * v
    highlight = 0.16 * np.exp(-((v - 0.22) / 0.06) ** 2) * (0.6 + 0.4 * strands)
    shade = gradient * (0.9 + 0.1 * strands) + highlight
    rgb = np.asarray(colour, float)[None, None, :] * shade[..., None]
    return np.clip(np.round(rgb), 0, 255).astype(np.uint8)


def smooth_rim(phi: np.ndarray, theta: np.ndarray, radius: np.ndarray, cover: np.ndarray,
               sigma: float = RIM_SIGMA_CELLS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The grid nodes on the hair's rim moved onto a smooth outline (a named step on the grid, so
    the fringe and temples show no cell staircase): the rim is the covered nodes next to an
    uncovered one; each takes one Newton step, at most ``RIM_MAX_STEP`` cells, towards the 0.5
    level of the coverage blurred by ``sigma`` cells, and its radius is read there (bilinear).
    Returns the nodes' (phi, theta, radius), each (N_PHI, N_THETA + 1); the seam column keeps
    repeating the first."""
    cov = cover[:, :-1].astype(float)
    field = ndimage.gaussian_filter(cov, sigma, mode=("nearest", "wrap"))
    covered = cover[:, :-1]
    open_nb = ndimage.binary_dilation(~covered, structure=np.ones((3, 3), bool), border_value=0)
    open_nb |= np.roll(~covered, 1, axis=1) | np.roll(~covered, -1, axis=1)
    rim = covered & open_nb
    rows, cols = np.nonzero(rim)
    if not len(rows):
        return phi, theta, radius
    g_row, g_col = np.gradient(field, axis=0), (np.roll(field, -1, axis=1) - np.roll(field, 1, axis=1)) / 2.0
    gr, gc = g_row[rows, cols], g_col[rows, cols]
    norm2 = gr * gr + gc * gc
    ok = norm2 > 1e-6
    step = np.where(ok, (0.5 - field[rows, cols]) / np.where(ok, norm2, 1.0), 0.0)
    dr, dc = step * gr, step * gc
    length = np.hypot(dr, dc)
    scale = np.minimum(1.0, RIM_MAX_STEP / np.maximum(length, 1e-12))
    new_r = np.clip(rows + dr * scale, 0.0, N_PHI - 1.0)
    new_c = cols + dc * scale
    step_phi = (phi[1, 0] - phi[0, 0])
    step_theta = (theta[0, 1] - theta[0, 0])
    phi, theta, radius = phi.copy(), theta.copy(), radius.copy()
    wrapped = np.pad(radius[:, :-1], ((0, 0), (0, 1)), mode="wrap")
    rad = ndimage.map_coordinates(wrapped, [new_r, new_c % N_THETA], order=1, mode="nearest")
    phi[rows, cols] = phi[0, 0] + new_r * step_phi
    theta[rows, cols] = theta[0, 0] + new_c * step_theta
    radius[rows, cols] = rad
    phi[:, -1], theta[:, -1], radius[:, -1] = phi[:, 0], theta[:, 0] + 2 * np.pi, radius[:, 0]
    return phi, theta, radius


def build_hair_shell(head: HeadFrame, pose: Pose, region: HairRegion, joint: str | None = None) -> Hair | None:
    """The hair mesh over ``head`` for the photo's ``region`` seen through ``pose`` (module
    docstring), or None when no grid cell is covered."""
    radius, cover = hair_radii(head, pose, region)
    phi, theta = grid()
    phi, theta, radius = smooth_rim(phi, theta, radius, cover)
    points = head.centre + directions(phi, theta) * radius[..., None]
    n_rows, n_cols = cover.shape
    ids = np.arange(n_rows * n_cols).reshape(n_rows, n_cols)
    a, b = ids[:-1, :-1], ids[:-1, 1:]
    c, d = ids[1:, 1:], ids[1:, :-1]
    cell = cover[:-1, :-1] & cover[:-1, 1:] & cover[1:, 1:] & cover[1:, :-1]
    tris = np.concatenate([np.stack([a, b, c], -1)[cell], np.stack([a, c, d], -1)[cell]])
    # the top row is one point (the pole): drop the triangles that collapse onto it
    flat = points.reshape(-1, 3)
    e = np.linalg.norm(np.cross(flat[tris[:, 1]] - flat[tris[:, 0]], flat[tris[:, 2]] - flat[tris[:, 0]]), axis=1)
    tris = tris[e > 1e-12]
    if not len(tris):
        return None
    used, inverse = np.unique(tris, return_inverse=True)
    uv = np.column_stack([(theta.reshape(-1) + np.pi) / (2 * np.pi),
                          1.0 - (phi.reshape(-1) - np.radians(PHI_MIN_DEG)) / np.radians(90.0 - PHI_MIN_DEG)])
    return Hair(vertices=flat[used], faces=inverse.reshape(-1, 3).astype(np.int64), uv=uv[used],
                texture=hair_texture(region.colour), colour=np.asarray(region.colour, float), joint=joint)
