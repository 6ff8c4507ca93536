"""How well identity-only ICT fits recover a face's shape, on the detector's response and on the
geometric landmark correspondence.

    PYTHONPATH=src python bench/bench_ict_identity.py [--seeds 6]

Two measurements, both reading ../shared (skipped where absent):

1. Known ICT identities (seeds 1..N, alpha ~ N(0, 1) clipped to +-2 std), rendered at 768 px with
   the sample avatar's atlas at yaw 0 and 20 deg, detected as ``make`` detects: the face-region
   vertex error after a similarity, as a ratio to the mean face's, and the correlation of the
   fitted coefficients with the truth.
2. The menpo3d "james" scan (a real face with its own photo texture), rendered at yaw -20, 0 and
   20 deg: mean distance from the fitted inner face (the ICT face vertices inside the iBUG-68
   outline) to the scan surface, after a similarity on 46 of the 68 labelled points refined by
   ICP, against the mean face and against ICT's best 3D fit of the scan (20 modes).

Prints medians (and the per-case rows).  A record of accuracy, not a timed benchmark.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
ICT = SHARED / "ict-facekit"
JAMES = SHARED / "evaldata" / "scan3d_menpo3d_james"
SIZE = (768, 768)
BACKGROUND = (128, 128, 128)
# iBUG ids of the james labels used for the alignment (the chin, nose and mouth groups are in
# iBUG order in its ljson; the eye and brow groups are ordered differently)
IBUG_IDS = np.r_[0:17, 27:36, 48:68]
JAMES_IDS = np.r_[0:17, 34:43, 48:68]


def similarity(src: np.ndarray, dst: np.ndarray):
    """(s, R, t) least-squares similarity taking src (m, 3) onto dst (m, 3) (Umeyama 1991)."""
    from toonface.geom.align import estimate_similarity_weighted

    pose = estimate_similarity_weighted(src, dst)
    return pose.scale, pose.rotation, pose.translation


def face_error(model, vertices: np.ndarray, truth: np.ndarray) -> float:
    face = model.parts["face"]
    s, r, t = similarity(vertices[face], truth[face])
    return float(np.linalg.norm(s * vertices[face] @ r.T + t - truth[face], axis=1).mean())


def render_detect(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, texture: np.ndarray, yaw: float,
                  label: str):
    """MediaPipe's detection (as ``make`` detects) on a lambert render of the textured mesh at
    ``yaw`` degrees, 768 px, on mid grey."""
    from toonface.landmarks.detect import detect_face
    from toonface.render.gl import orbit_view, render_meshes
    from toonface.types import LoadedImage

    view = orbit_view(vertices, yaw, 0.0, size=SIZE, margin=0.1)
    rgb, _ = render_meshes([(vertices, faces, uv, texture)], view, SIZE, background=BACKGROUND, shading="lambert")
    return detect_face(LoadedImage(rgb, label, SIZE), with_mask=False)[0]


def known_identities(model, response, seeds: int) -> None:
    import toonface
    from toonface.fit.coarse_morphable import fit_coarse_morphable

    avatar = toonface.make_avatar(toonface.sample_portrait(768), template=f"ict:{ICT}", style="none")
    k = len(model.identity_basis)
    rows = []
    for seed in range(1, seeds + 1):
        alpha = np.clip(np.random.default_rng(seed).normal(size=k), -2.0, 2.0)
        truth = model.vertices + np.tensordot(alpha, model.identity_basis, axes=1)
        base = face_error(model, model.vertices, truth)
        for yaw in (0.0, 20.0):
            obs = render_detect(truth, avatar.faces, avatar.texture.uv, avatar.texture.image, yaw, f"seed {seed}")
            row = [seed, yaw]
            for resp in (response, None):
                fit = fit_coarse_morphable(model, obs, adjust="id", response=resp)
                row += [face_error(model, fit.vertices, truth) / base,
                        float(np.corrcoef(fit.identity_coefficients, alpha)[0, 1])]
            rows.append(row)
            print(f"  seed {seed} yaw {yaw:4.0f}: response ratio {row[2]:.2f} corr {row[3]:+.2f} | "
                  f"geometric ratio {row[4]:.2f} corr {row[5]:+.2f}", flush=True)
    r = np.array(rows)
    print(f"known identities ({len(r)} renders): median ratio to the mean face: response {np.median(r[:, 2]):.2f} "
          f"(max {r[:, 2].max():.2f}), geometric {np.median(r[:, 4]):.2f}; median corr: response "
          f"{np.median(r[:, 3]):.2f}, geometric {np.median(r[:, 5]):.2f}")


def james_scan(model, response) -> None:
    import trimesh
    from PIL import Image
    from scipy.spatial import cKDTree

    from toonface.fit.coarse_morphable import fit_coarse_morphable

    mesh = trimesh.load(JAMES / "james.obj", process=False)
    flip = np.array([-1.0, -1.0, 1.0])   # the scan is upside down in our frame: turn it about z
    verts, faces, uv = np.asarray(mesh.vertices) * flip, np.asarray(mesh.faces), np.asarray(mesh.visual.uv)
    labels = np.asarray(json.loads((JAMES / "james.ljson").read_text())["groups"]["LJSON"]["landmarks"]["points"],
                        float) * flip
    texture = np.asarray(Image.open(JAMES / "james.jpg").convert("RGB"))
    scan = trimesh.Trimesh(verts, faces, process=False)
    samples = trimesh.sample.sample_surface_even(scan, 200_000, seed=0)[0]
    tree = cKDTree(samples)
    from matplotlib.path import Path as Outline

    mean68 = model.landmarks68.evaluate(model.vertices, model.faces)
    face = model.parts["face"]
    inner = face[Outline(mean68[np.r_[0:17, 26:16:-1], :2]).contains_points(model.vertices[face, :2])]

    def align(v: np.ndarray):
        s, r, t = similarity(model.landmarks68.evaluate(v, model.faces)[IBUG_IDS], labels[JAMES_IDS])
        for _ in range(10):
            _, i = tree.query(s * v[inner] @ r.T + t)
            s, r, t = similarity(v[inner], samples[i])
        return s, r, t

    def surface_error(v: np.ndarray) -> float:
        s, r, t = align(v)
        return float(tree.query(s * v[inner] @ r.T + t)[0].mean())

    # ICT's best: identity coefficients fitted to the scan in 3D (ICP, the same inner face)
    basis = model.identity_basis[:, inner].reshape(len(model.identity_basis), -1).T
    alpha = np.zeros(len(model.identity_basis))
    for _ in range(8):
        v = model.vertices + np.tensordot(alpha, model.identity_basis, axes=1)
        s, r, t = align(v)
        _, i = tree.query(s * v[inner] @ r.T + t)
        target = ((samples[i] - t) @ r) / s
        alpha = np.linalg.solve(basis.T @ basis + 1e-6 * np.eye(len(alpha)),
                                basis.T @ (target - model.vertices[inner]).ravel())
    best = surface_error(model.vertices + np.tensordot(alpha, model.identity_basis, axes=1))
    mean = surface_error(model.vertices)
    rows = []
    for yaw in (-20.0, 0.0, 20.0):
        obs = render_detect(verts, faces, uv, texture, yaw, f"james yaw {yaw:g}")
        row = [yaw]
        for resp in (response, None):
            for adjust in ("id", "id+exp"):
                row.append(surface_error(fit_coarse_morphable(model, obs, adjust=adjust, response=resp).vertices))
        rows.append(row)
        print(f"  james yaw {yaw:4.0f}: response id {row[1]:.2f} id+exp {row[2]:.2f} | "
              f"geometric id {row[3]:.2f} id+exp {row[4]:.2f} (scan units, mm)", flush=True)
    r = np.array(rows)
    print(f"james scan: mean face {mean:.2f}, ICT's best 3D fit {best:.2f}; median over 3 views: "
          f"response id {np.median(r[:, 1]):.2f}, id+exp {np.median(r[:, 2]):.2f}; "
          f"geometric id {np.median(r[:, 3]):.2f}, id+exp {np.median(r[:, 4]):.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=6, help="known identities to render (default 6)")
    args = ap.parse_args()
    if not (ICT / "FaceXModel" / "generic_neutral_mesh.obj").is_file():
        print(f"skipped: no ICT-FaceKit at {ICT}")
        return
    from toonface.templates.ict.mesh import load_ict_template
    from toonface.templates.response import detector_response

    model = load_ict_template(ICT)
    response = detector_response(model)
    known_identities(model, response, args.seeds)
    if (JAMES / "james.obj").is_file():
        james_scan(model, response)
    else:
        print(f"james scan skipped: {JAMES} is absent")


if __name__ == "__main__":
    main()
