"""Matplotlib (Agg) figures of dataset meshes: a quick visual check of the generated objects."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import trimesh

# Light from the viewer's upper left, so that tops and the near side read as bright.
_LIGHT = np.array([-0.4, -0.6, 0.7]) / np.linalg.norm([-0.4, -0.6, 0.7])


def plot_meshes_grid(
    meshes: Sequence[trimesh.Trimesh],
    titles: Sequence[str],
    path: str,
    ncols: int | None = None,
    elev: float = 30.0,
    azim: float = -60.0,
) -> None:
    """Write a PNG grid with one shaded 3D view of each mesh, at equal scale per panel (each
    panel's axes span the mesh's largest extent, so shapes are not stretched)."""
    if len(meshes) != len(titles):
        raise ValueError(f"{len(meshes)} meshes but {len(titles)} titles")
    if not meshes:
        raise ValueError("no meshes to plot")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    ncols = ncols or min(4, len(meshes))
    nrows = math.ceil(len(meshes) / ncols)
    e, a = np.deg2rad(elev), np.deg2rad(azim)
    eye = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    fig = plt.figure(figsize=(3.2 * ncols, 3.2 * nrows), dpi=110)
    for k, (mesh, title) in enumerate(zip(meshes, titles, strict=True)):
        ax = fig.add_subplot(nrows, ncols, k + 1, projection="3d")
        # Matplotlib sorts polygons by centroid depth only, so large back faces can paint over
        # front ones: draw only the faces turned towards the camera.
        front = mesh.face_normals @ eye > 0.0
        shade = 0.3 + 0.7 * np.clip(mesh.face_normals[front] @ _LIGHT, 0.0, 1.0)
        colour = np.column_stack([0.35 * shade, 0.55 * shade, 0.85 * shade, np.ones_like(shade)])
        ax.add_collection3d(
            Poly3DCollection(mesh.triangles[front], facecolors=colour, linewidths=0)
        )
        centre = mesh.bounds.mean(axis=0)
        half = 0.5 * mesh.extents.max()
        for axis, c in zip("xyz", centre, strict=True):
            getattr(ax, f"set_{axis}lim")(c - half, c + half)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=elev, azim=azim)
        ext_cm = " x ".join(f"{e * 100:.1f}" for e in mesh.extents)
        ax.set_title(f"{title}\n{ext_cm} cm", fontsize=8)
        ax.set_axis_off()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
