"""A graspnetAPI-compatible ``GraspGroup``: N x 17 array of parallel-jaw grasps.

Row layout (exactly graspnetAPI's): ``[score, width, height, depth, R (9, row-major),
t (3), object_id]``. ``R``'s columns are the gripper axes in the reference frame:
approach (x), closing direction (y), x cross y (z); ``t`` is the grasp centre between
the fingers; ``depth`` is how far the fingertips reach past ``t`` along the approach.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

__all__ = ["GRASP_ARRAY_LEN", "GraspGroup"]

GRASP_ARRAY_LEN = 17
"""Columns of one grasp row."""


class GraspGroup:
    """A batch of grasps stored as graspnetAPI's (N, 17) float array.

    Args:
        grasp_array: Rows in graspnetAPI layout; empty by default. Shape: (N, 17).
    """

    def __init__(self, grasp_array: np.ndarray | None = None):
        if grasp_array is None:
            grasp_array = np.zeros((0, GRASP_ARRAY_LEN), dtype=np.float64)
        arr = np.asarray(grasp_array, dtype=np.float64)
        if arr.ndim == 1 and arr.size == GRASP_ARRAY_LEN:
            arr = arr[None]
        if arr.ndim != 2 or arr.shape[1] != GRASP_ARRAY_LEN:
            raise ValueError(f"grasp array must have shape (N, {GRASP_ARRAY_LEN}), got {arr.shape}")
        self.grasp_group_array = arr

    # -- construction -------------------------------------------------------------------
    @classmethod
    def from_components(cls, scores: np.ndarray, widths_m: np.ndarray, heights_m: np.ndarray,
                        depths_m: np.ndarray, rotations: np.ndarray, translations_m: np.ndarray,
                        object_ids: np.ndarray | int = -1) -> GraspGroup:
        """Assemble from per-grasp fields (rotations Shape: (N, 3, 3), translations (N, 3))."""
        n = len(scores)
        arr = np.zeros((n, GRASP_ARRAY_LEN))
        arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3] = scores, widths_m, heights_m, depths_m
        arr[:, 4:13] = np.asarray(rotations).reshape(n, 9)
        arr[:, 13:16] = translations_m
        arr[:, 16] = object_ids
        return cls(arr)

    @classmethod
    def from_npy(cls, path) -> GraspGroup:
        """Load an array saved by :meth:`save_npy` (or by graspnetAPI)."""
        return cls(np.load(path))

    def save_npy(self, path) -> None:
        """Save the raw (N, 17) array."""
        np.save(path, self.grasp_group_array)

    def to_array(self) -> np.ndarray:
        """A copy of the raw array. Shape: (N, 17)."""
        return self.grasp_group_array.copy()

    # -- fields ---------------------------------------------------------------------------
    @property
    def scores(self) -> np.ndarray:
        """Shape: (N,)."""
        return self.grasp_group_array[:, 0]

    @property
    def widths(self) -> np.ndarray:
        """Opening between the pads, metres. Shape: (N,)."""
        return self.grasp_group_array[:, 1]

    @property
    def heights(self) -> np.ndarray:
        """Pad extent across the closing plane, metres. Shape: (N,)."""
        return self.grasp_group_array[:, 2]

    @property
    def depths(self) -> np.ndarray:
        """Fingertip reach past the centre along the approach, metres. Shape: (N,)."""
        return self.grasp_group_array[:, 3]

    @property
    def rotation_matrices(self) -> np.ndarray:
        """Columns: approach, closing, approach x closing. Shape: (N, 3, 3)."""
        return self.grasp_group_array[:, 4:13].reshape(-1, 3, 3)

    @property
    def translations(self) -> np.ndarray:
        """Grasp centres, metres. Shape: (N, 3)."""
        return self.grasp_group_array[:, 13:16]

    @property
    def object_ids(self) -> np.ndarray:
        """Shape: (N,)."""
        return self.grasp_group_array[:, 16]

    @property
    def approach_vectors(self) -> np.ndarray:
        """Unit approach directions. Shape: (N, 3)."""
        return self.rotation_matrices[:, :, 0]

    @property
    def closing_vectors(self) -> np.ndarray:
        """Unit finger-closing directions. Shape: (N, 3)."""
        return self.rotation_matrices[:, :, 1]

    # -- container ------------------------------------------------------------------------
    def __len__(self) -> int:
        return self.grasp_group_array.shape[0]

    def __getitem__(self, index) -> GraspGroup:
        """Sub-group from an int, slice, index array or boolean mask."""
        if isinstance(index, (int, np.integer)):
            return GraspGroup(self.grasp_group_array[index][None])
        return GraspGroup(self.grasp_group_array[index])

    def __iter__(self) -> Iterator[np.ndarray]:
        return iter(self.grasp_group_array)

    def __repr__(self) -> str:
        best = f", best score {self.scores.max():.3f}" if len(self) else ""
        return f"GraspGroup({len(self)} grasps{best})"

    @staticmethod
    def concatenate(groups: list[GraspGroup]) -> GraspGroup:
        """One group holding all rows of ``groups``."""
        if not groups:
            return GraspGroup()
        return GraspGroup(np.concatenate([g.grasp_group_array for g in groups], axis=0))

    def sort_by_score(self, reverse: bool = False) -> GraspGroup:
        """New group sorted by score, best first unless ``reverse`` (graspnetAPI semantics)."""
        order = np.argsort(self.scores, kind="stable")
        if not reverse:
            order = order[::-1]
        return GraspGroup(self.grasp_group_array[order])

    def top_k(self, k: int) -> GraspGroup:
        """The ``k`` best-scoring grasps, best first."""
        return self.sort_by_score()[: max(int(k), 0)]

    # -- geometry -------------------------------------------------------------------------
    def transform(self, T: np.ndarray) -> GraspGroup:
        """Express the grasps in another frame.

        Args:
            T: Rigid transform ``T_new_from_current``. Shape: (4, 4).

        Returns:
            A new group; widths, depths and scores unchanged.
        """
        arr = self.grasp_group_array.copy()
        R, t = T[:3, :3], T[:3, 3]
        arr[:, 4:13] = np.einsum("ij,njk->nik", R, self.rotation_matrices).reshape(-1, 9)
        arr[:, 13:16] = self.translations @ R.T + t
        return GraspGroup(arr)

    def poses(self) -> np.ndarray:
        """Homogeneous poses of the gripper frames (origin at the grasp centre). Shape: (N, 4, 4)."""
        n = len(self)
        out = np.tile(np.eye(4), (n, 1, 1))
        out[:, :3, :3] = self.rotation_matrices
        out[:, :3, 3] = self.translations
        return out

    def nms(self, translation_thresh_m: float = 0.03, rotation_thresh_rad: float = np.deg2rad(30.0),
            symmetric: bool = True) -> GraspGroup:
        """Greedy non-maximum suppression, best first (graspnetAPI's thresholds).

        A grasp is dropped if a better kept grasp lies within both thresholds. With
        ``symmetric``, a rotation by pi about the approach counts as the same grasp.
        The greedy pass is exact but vectorised: it iterates a keep-vector to its fixed
        point over the (N, N) conflict matrix instead of looping over grasps.

        Returns:
            Kept grasps, sorted best first.
        """
        g = self.sort_by_score()
        n = len(g)
        if n <= 1:
            return g
        t = g.translations
        R = g.rotation_matrices
        close = np.linalg.norm(t[:, None] - t[None], axis=-1) < translation_thresh_m
        cos = (np.einsum("nij,mij->nm", R, R) - 1.0) / 2.0  # trace(Ri^T Rj)
        if symmetric:
            Rf = R * np.array([1.0, -1.0, -1.0])  # flip closing and normal axes
            cos = np.maximum(cos, (np.einsum("nij,mij->nm", R, Rf) - 1.0) / 2.0)
        similar = np.arccos(np.clip(cos, -1.0, 1.0)) < rotation_thresh_rad
        conflict = np.triu(close & similar, k=1)  # conflict[i, j]: i better than j
        keep = np.ones(n, dtype=bool)
        for _ in range(n):  # converges in (longest suppression chain) iterations
            new_keep = ~np.any(conflict & keep[:, None], axis=0)
            if np.array_equal(new_keep, keep):
                break
            keep = new_keep
        return g[keep]
