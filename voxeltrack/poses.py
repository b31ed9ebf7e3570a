"""The 3D poses that estimation hands to tracking, occlusion reasoning and the stores."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Poses3D:
    """Poses of P people in one frame: ``joints`` (P, 15, 3) in world mm (the paper's joint order, see
    ``skeleton.JOINTS``), ``scores`` (P,) detection confidence in [0, 1] (the root peak's value)."""

    joints: np.ndarray  # (P, J, 3) world mm
    scores: np.ndarray  # (P,)

    def __post_init__(self) -> None:
        joints = np.asarray(self.joints, dtype=np.float64).reshape(-1, *np.shape(self.joints)[-2:])
        object.__setattr__(self, "joints", joints)
        object.__setattr__(self, "scores", np.asarray(self.scores, dtype=np.float64).reshape(-1))
        if self.joints.shape[0] != self.scores.shape[0]:
            raise ValueError(f"{self.joints.shape[0]} poses but {self.scores.shape[0]} scores")

    def __len__(self) -> int:
        return int(self.joints.shape[0])

    @classmethod
    def empty(cls, num_joints: int = 15) -> Poses3D:
        return cls(joints=np.zeros((0, num_joints, 3)), scores=np.zeros(0))
