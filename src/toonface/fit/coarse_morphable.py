"""Coarse reconstruction with a morphable model (paper Sec. 3.1, Eq. 1-8; Table 2 variants).

For a FaceModel with an identity basis (ICT-FaceKit) the shape is

    S(alpha, beta) = S_0 + sum_k alpha_k A_id[k] + sum_j beta_j A_exp[j]          (Eq. 1-3)

seen through a scaled orthographic camera ``p = s * Pi * R * v + t`` (Eq. 4).  The fit alternates
(Eq. 7-8)

(a) the pose, by weighted Umeyama on MediaPipe's expression-stable (procrustes) landmarks with
    their detected depth (the same estimator as :func:`toonface.fit.coarse.fit_pose`), on the current
    shape;
(b) the coefficients, by bounded linear least squares on the 2D landmarks (Eq. 5) with the
    Tikhonov prior of Eq. 6:
        min_c  sum_i w_i ||(p_i(c) - q_i) / s||^2 + lambda_id ||alpha||^2
                                                  + lambda_exp ||beta - beta_0||^2

    Residuals are divided by the pose scale ``s`` (px per metre), so they are metres on the face
    and the lambdas (m^2) do not depend on the image size.  ``alpha`` is in units of ICT's
    standard deviations (bounded to +-``ALPHA_BOUND``), ``beta`` in [0, 1].

Landmarks: MediaPipe's 478 points through the model's dense correspondence
(``landmarks478`` / ``landmark_vertices``), except the face-oval points on the jaw, which are
replaced by the iBUG-68 jaw contour (0-16, MediaPipe's points mixed by
data/ibug68_mediapipe.json) with pose-dependent correspondences: each detected contour point is
matched to the nearest projection among its side's Multi-PIE vertices and ICT's extended
jawline set (the silhouette moves over the jaw as the head turns; eos' contour fitting does the
same).

Landmarks of the detector's own model (``response``, detector_response.py; the pipeline's
default for ICT): MediaPipe's 468 points where MediaPipe was measured to report them on renders
of the template, moving with the identity as measured, the jaw contour as above, and the pose
refitted to the 2D points alone (``refine_pose_2d``).  Through the geometric correspondence
identity-only fits of known identities were worse than the mean face; on the response they
beat it (tests/test_ict_identity_render.py).

Variants (paper Table 2): ``adjust="exp"`` fits the expression only (identity = mean), ``"id+exp"``
both (default), ``"id"`` the identity only (expression = neutral).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import lsq_linear

from toonface.fit.coarse import image_to_camera, project_orthographic
from toonface.geom.align import estimate_similarity_weighted
from toonface.landmarks.ibug68 import ibug68_mixing_matrix
from toonface.types import CoarseFit, FaceModel, FaceObservation, Pose

LAMBDA_ID = 2.0e-3 ** 2     # m^2: a 2 mm landmark noise against unit-variance identity modes
# on the detector's response: 4 mm (bench/bench_ict_identity.py without the jaw contour: known
# identities' median ratio to the mean face 0.72 / max 0.99 against 0.70 / 1.10 at 2 mm; the
# james scan 2.93 against 3.34 mm)
LAMBDA_ID_RESPONSE = 4.0e-3 ** 2
LAMBDA_EXP = 2.0e-3 ** 2    # m^2 per unit of expression weight
ALPHA_BOUND = 4.0
JAW_CONTOUR_WEIGHT = 1.0
ADJUST = ("exp", "id+exp", "id")


@dataclass(frozen=True)
class LandmarkBasis:
    """The model restricted to a set of surface points: ``x = mean + basis @ c`` per point.

    mean : (m, 3) float; basis : (m, 3, K) float with K = identity modes + expression shapes.
    """

    mean: np.ndarray
    basis: np.ndarray


def model_basis(model: FaceModel) -> tuple[np.ndarray, list[str]]:
    """(K, n, 3) stacked identity modes then expression shapes, and the expression names."""
    names = sorted(model.expressions)
    ident = model.identity_basis if model.identity_basis is not None else np.zeros((0,) + model.vertices.shape)
    expr = np.stack([model.expressions[k] for k in names]) if names else np.zeros((0,) + model.vertices.shape)
    return np.concatenate([ident, expr]), names


_CACHE: dict[int, tuple] = {}


def _prepared(model: FaceModel):
    """Per-model precomputation (cached by object identity): the basis rows of every vertex
    that can be a landmark, as (K, n, 3) float; the expression names."""
    key = id(model)
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is model:
        return hit[1], hit[2]
    basis, names = model_basis(model)
    _CACHE.clear()
    _CACHE[key] = (model, basis, names)
    return basis, names


def _landmark_rows(model: FaceModel):
    """Dense-correspondence landmark ids used by the fit (MediaPipe ids) and their weights."""
    mix = _ibug68_mix()
    jaw_ids = np.unique(np.flatnonzero(mix[:17].any(axis=0)))
    has = model.landmark_vertices >= 0
    has[jaw_ids] = False
    return np.flatnonzero(has)


def _ibug68_mix() -> np.ndarray:
    return ibug68_mixing_matrix()


def _points_rows(model: FaceModel, mp_ids: np.ndarray):
    """(m, 3) triangle corner vertex ids and (m, 3) weights for MediaPipe ids."""
    if model.landmarks478 is not None:
        corners = model.faces[model.landmarks478.faces[mp_ids]]
        return corners, model.landmarks478.bary[mp_ids]
    v = model.landmark_vertices[mp_ids]
    return np.stack([v, v, v], axis=1), np.tile([1.0, 0.0, 0.0], (len(mp_ids), 1))


def jaw_candidates(model: FaceModel) -> tuple[np.ndarray, np.ndarray]:
    """Candidate vertices for the subject's right (68 points 0-7) and left (9-16) jaw contour."""
    lm = model.parts["landmarks68_vertices"]
    right = np.unique(np.concatenate([lm[0:8], model.parts["jaw_right_extended"]]))
    left = np.unique(np.concatenate([lm[9:17], model.parts["jaw_left_extended"]]))
    return right, left


def contour_correspondences(model: FaceModel, pose: Pose, vertices: np.ndarray,
                            contour2d: np.ndarray) -> np.ndarray:
    """(17,) vertex ids for the detected iBUG jaw points (17, 2) px: for each point the
    candidate of its side whose projection is nearest; the chin (8) keeps its Multi-PIE vertex."""
    lm = model.parts["landmarks68_vertices"]
    right, left = jaw_candidates(model)
    out = lm[:17].copy()
    for cand, rng in ((right, range(0, 8)), (left, range(9, 17))):
        proj = project_orthographic(pose, vertices[cand])
        for i in rng:
            out[i] = cand[np.argmin(np.sum((proj - contour2d[i]) ** 2, axis=1))]
    return out


def fit_coefficients_linear(pose: Pose, mean: np.ndarray, basis: np.ndarray, targets2d: np.ndarray,
                            weights: np.ndarray, reg: np.ndarray, prior: np.ndarray,
                            lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Paper Eq. 5-6 as one bounded linear least-squares problem.

    mean (m, 3) and basis (m, 3, K): the landmark points ``mean + basis @ c`` in the model frame;
    targets2d (m, 2) image px; weights (m,); reg (K,) Tikhonov weights (m^2); prior (K,) the
    values the prior pulls to; lower/upper (K,) bounds.  Returns c (K,).
    """
    s = pose.scale
    r01 = pose.rotation[:2] * np.array([[1.0], [-1.0]])  # image x, y rows (y flipped)
    t01 = pose.translation[:2] * np.array([1.0, -1.0])
    base = s * mean @ r01.T + t01                        # (m, 2) px
    jac = s * np.einsum("ad,mdk->mak", r01, basis)       # (m, 2, K) px per unit
    sw = np.sqrt(weights)[:, None, None] / s
    a = (jac * sw).reshape(-1, basis.shape[2])
    b = ((targets2d - base) * sw[:, :, 0]).ravel()
    # normal equations (K x K), then the bounded problem on their Cholesky factor: the same
    # minimiser as on the tall (2m + K, K) system, at a fraction of the cost
    h = a.T @ a + np.diag(reg)
    g = a.T @ b + reg * prior
    chol = np.linalg.cholesky(h)                         # h = chol @ chol.T
    rhs = np.linalg.solve(chol, g)
    c = np.linalg.solve(chol.T, rhs)
    if np.all((c >= lower) & (c <= upper)):
        return c
    return lsq_linear(chol.T, rhs, bounds=(lower, upper), method="bvls").x


def refine_pose_2d(pose: Pose, points: np.ndarray, targets2d: np.ndarray) -> Pose:
    """Paper Eq. 4 fitted to the 2D landmarks alone: the rotation, scale and image translation
    minimising ``sum_i ||s Pi R x_i + t - q_i||^2 / s^2`` (metres on the face) from ``pose``
    (Levenberg-Marquardt; the depth translation is kept).  points (m, 3) model frame, targets2d
    (m, 2) px.  MediaPipe's depth tilts the Umeyama pose by several degrees of pitch on renders
    of known pose; its 2D points do not."""
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    tz = float(pose.translation[2])

    def unpack(x: np.ndarray) -> Pose:
        return Pose(Rotation.from_rotvec(x[:3]).as_matrix(), float(np.exp(x[3])), np.array([x[4], x[5], tz]))

    def residual(x: np.ndarray) -> np.ndarray:
        p = unpack(x)
        return ((project_orthographic(p, points) - targets2d) / p.scale).ravel()

    x0 = np.r_[Rotation.from_matrix(pose.rotation).as_rotvec(), np.log(pose.scale), pose.translation[:2]]
    return unpack(least_squares(residual, x0, method="lm").x)


def fit_coarse_morphable(model: FaceModel, obs: FaceObservation, adjust: str = "id+exp",
                         iterations: int = 4, lambda_id: float | None = None, lambda_exp: float = LAMBDA_EXP,
                         expression_prior: str = "zero", contour: bool = True,
                         response=None) -> CoarseFit:
    """Pose, identity and expression coefficients from the detected landmarks (paper Eq. 7-8).

    model : a FaceModel with ``identity_basis`` (k, n, 3) and ``expressions``.
    obs : the detection (478 landmarks, image px).
    adjust : "id+exp" (paper's full fit), "exp" (identity stays the mean), "id" (no expression).
    iterations : rounds of pose then coefficients.
    lambda_id, lambda_exp : Eq. 6 weights in m^2 (see the module docstring); ``lambda_id`` None:
        LAMBDA_ID, or LAMBDA_ID_RESPONSE with a ``response``.
    expression_prior : "zero" (Eq. 6) or "detected" (pull ``beta`` to MediaPipe's ARKit scores).
    contour : match the jaw points to the silhouette among ICT's jawline vertices, which follows
        the pose (else the model's own iBUG jaw surface points, fixed; on a ``response``, its own
        face-oval points).
    response : a detector_response.DetectorResponse: the landmarks are MediaPipe's 468 mesh
        points as the detector reports them (``mean + basis @ alpha``, measured on renders; the
        expressions move them as the surface does), those on the jaw replaced by the contour
        (with ``contour``), and the pose is refitted to the 2D points each round
        (``refine_pose_2d``).  None: the geometric correspondence (``landmarks478``), the pose
        from the detected depth.
    Returns a CoarseFit whose vertices are the fitted shape (identity and expression) in the
    model frame, with the coefficients.
    """
    if adjust not in ADJUST:
        raise ValueError(f"adjust must be one of {ADJUST}, not {adjust!r}")
    basis, names = _prepared(model)
    k_id = 0 if model.identity_basis is None else len(model.identity_basis)
    k = basis.shape[0]
    use = np.zeros(k, dtype=bool)
    if "id" in adjust:
        use[:k_id] = True
    if "exp" in adjust:
        use[k_id:] = True
    if lambda_id is None:
        lambda_id = LAMBDA_ID if response is None else LAMBDA_ID_RESPONSE
    reg = np.concatenate([np.full(k_id, lambda_id), np.full(k - k_id, lambda_exp)])
    prior = np.zeros(k)
    if expression_prior == "detected":
        prior[k_id:] = [float(obs.blendshapes.get(n, 0.0)) for n in names]
    lower = np.concatenate([np.full(k_id, -ALPHA_BOUND), np.zeros(k - k_id)])
    upper = np.concatenate([np.full(k_id, ALPHA_BOUND), np.ones(k - k_id)])

    if response is not None:
        return _fit_with_response(model, obs, response, use, reg, prior, lower, upper, iterations,
                                  basis, names, k_id, contour)
    mp_ids = _landmark_rows(model)
    corners, bary = _points_rows(model, mp_ids)
    contour2d = (_ibug68_mix() @ obs.landmarks[:, :2])[:17]
    lm68 = model.parts["landmarks68_vertices"]
    targets = np.vstack([obs.landmarks[mp_ids, :2], contour2d])
    weights = np.concatenate([np.ones(len(mp_ids)), np.full(17, JAW_CONTOUR_WEIGHT)])
    pose_corners, pose_bary = _points_rows(model, model.pose_landmarks)
    pose_cam = image_to_camera(obs.landmarks[model.pose_landmarks])

    c = np.zeros(k)

    def shape_at(vids: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mean = np.einsum("mj,mjd->md", w, model.vertices[vids])
        b = np.einsum("mj,kmjd->mdk", w, basis[:, vids])
        return mean, b

    def positions(vids, w):
        mean, b = shape_at(vids, w)
        return mean + b @ c

    jaw = lm68[:17]
    pose = estimate_similarity_weighted(positions(pose_corners, pose_bary), pose_cam, model.pose_weights)
    for _ in range(iterations):
        if contour:
            # the candidates' positions on the current shape
            cand = np.unique(np.concatenate([*jaw_candidates(model), lm68[:17]]))
            cur = np.zeros((len(model.vertices), 3))
            cur[cand] = positions(np.stack([cand] * 3, 1), np.tile([1.0, 0, 0], (len(cand), 1)))
            jaw = contour_correspondences(model, pose, cur, contour2d)
        if contour:
            jaw_corners = np.stack([jaw] * 3, axis=1)
            jaw_bary = np.tile([1.0, 0.0, 0.0], (17, 1))
        else:
            # the model's own iBUG jaw surface points: the same MediaPipe mixes as contour2d
            jaw_corners = model.faces[model.landmarks68.faces[:17]]
            jaw_bary = model.landmarks68.bary[:17]
        mean, b = shape_at(np.vstack([corners, jaw_corners]), np.vstack([bary, jaw_bary]))
        fixed = b[:, :, ~use] @ c[~use]
        c_use = fit_coefficients_linear(pose, mean + fixed, b[:, :, use], targets, weights, reg[use],
                                        prior[use], lower[use], upper[use])
        c[use] = c_use
        pose = estimate_similarity_weighted(positions(pose_corners, pose_bary), pose_cam, model.pose_weights)

    vertices = model.vertices + np.tensordot(c, basis, axes=1)
    mean, b = shape_at(np.vstack([corners, jaw_corners]), np.vstack([bary, jaw_bary]))
    proj = project_orthographic(pose, mean + b @ c)
    residual = float(np.sqrt(np.mean(np.sum((proj - targets) ** 2, axis=1))))
    return CoarseFit(pose, vertices, dict(obs.blendshapes), residual,
                     identity_coefficients=c[:k_id].copy(),
                     expression_coefficients={n: float(v) for n, v in zip(names, c[k_id:])})


def _fit_with_response(model: FaceModel, obs: FaceObservation, response, use: np.ndarray, reg: np.ndarray,
                       prior: np.ndarray, lower: np.ndarray, upper: np.ndarray, iterations: int,
                       basis: np.ndarray, names: list[str], k_id: int, contour: bool) -> CoarseFit:
    """``fit_coarse_morphable`` on the detector's response model (see its ``response``).  With
    ``contour`` the face-oval points on the jaw are replaced, as in the geometric fit, by the
    iBUG jaw contour matched each round to the silhouette among ICT's jawline vertices (the
    response's points are fixed on the head; the silhouette moves over the jaw with the pose)."""
    ids = np.arange(len(response.mean))
    if contour:
        jaw_ids = np.flatnonzero(_ibug68_mix()[:17].any(axis=0))
        ids = np.setdiff1d(ids, jaw_ids)
    corners, bary = _points_rows(model, ids)
    expr = np.einsum("mj,kmjd->mdk", bary, basis[k_id:][:, corners])      # (m, 3, K_exp) geometric
    mean_r = response.mean[ids]
    basis_r = np.concatenate([response.basis[ids], expr], axis=2)         # (m, 3, K)
    targets = obs.landmarks[ids, :2]
    contour2d = (_ibug68_mix() @ obs.landmarks[:, :2])[:17]
    lm68 = model.parts["landmarks68_vertices"]
    cand = np.unique(np.concatenate([*jaw_candidates(model), lm68[:17]]))
    c = np.zeros(basis.shape[0])
    pl = model.pose_landmarks
    pose = estimate_similarity_weighted(response.mean[pl], image_to_camera(obs.landmarks[pl]), model.pose_weights)

    def system(c: np.ndarray):
        """The landmark model (mean, basis) and targets: the response's points, then the jaw."""
        if not contour:
            return mean_r, basis_r, targets
        cur = np.zeros((len(model.vertices), 3))
        cur[cand] = model.vertices[cand] + np.tensordot(c, basis[:, cand], axes=1)
        jaw = contour_correspondences(model, pose, cur, contour2d)
        return (np.vstack([mean_r, model.vertices[jaw]]),
                np.concatenate([basis_r, np.moveaxis(basis[:, jaw], 0, -1)]),
                np.vstack([targets, contour2d]))

    for _ in range(iterations):
        mean, lm_basis, tgt = system(c)
        pose = refine_pose_2d(pose, mean + lm_basis @ c, tgt)
        mean, lm_basis, tgt = system(c)
        fixed = lm_basis[:, :, ~use] @ c[~use]
        c[use] = fit_coefficients_linear(pose, mean + fixed, lm_basis[:, :, use], tgt, np.ones(len(tgt)),
                                         reg[use], prior[use], lower[use], upper[use])
    vertices = model.vertices + np.tensordot(c, basis, axes=1)
    mean, lm_basis, tgt = system(c)
    proj = project_orthographic(pose, mean + lm_basis @ c)
    residual = float(np.sqrt(np.mean(np.sum((proj - tgt) ** 2, axis=1))))
    return CoarseFit(pose, vertices, dict(obs.blendshapes), residual,
                     identity_coefficients=c[:k_id].copy(),
                     expression_coefficients={n: float(v) for n, v in zip(names, c[k_id:])})
