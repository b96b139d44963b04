"""RegistrationConfig: every parameter of ``register``, validated, with named defaults.

The fitting energy is normalized (divided by the total correspondence weight and by the
squared bounding-box diagonal of the target), so the λ's are scale free.
"""

from __future__ import annotations

from typing import Literal, Optional

from pydantic import Field, model_validator

from ..config_io import StrictModel


class RegistrationConfig(StrictModel):
    """Parameters of one registration; see docs/registration.md for what each one does."""

    method: Literal["bsi", "baseline"] = "bsi"
    # --- pre-processing
    align: Literal["none", "similarity", "global"] = "similarity"
    align_hypotheses: bool = Field(True, description="rank the identity, the align method's similarity and (with "
                                   "automatic correspondences) the matches' similarity by a short bounded run each "
                                   "and start from the best (registration.hypotheses); off with align: none")
    cage: Literal["auto", "solid", "enclosing", "interior"] = Field(
        "auto", description="auto: solid for a closed source or one with only small holes (articulated bodies), else enclosing")
    cage_tets: int = Field(16000, ge=50, le=500_000, description="tets of the (finest) cage")
    cage_file: Optional[str] = Field(None, description="a tet mesh (VTU, MSH, …) in the source's frame to use as "
                                     "the cage instead of building one; a run's cage_source.vtu can be reused")
    extrapolate: bool = Field(False, description="embed source vertices outside the cage by moving least "
                              "squares (no bound applies to them: reported as uncovered); otherwise every "
                              "vertex must lie in the cage")
    cage_margin: float = Field(0.02, gt=0, le=1.0)
    cage_levels: int = Field(2, ge=1, le=2, description="2: coarse to fine. A grid cage (solid, voxel enclosing) "
                             "of cage_tets tets runs what its parent cells (the grid of twice the cell size, about a "
                             "fifth of the tets) leave of the iterations (fine_iterations), each fine tet inside "
                             "one coarse tet, so the map carries over exactly. Other cages: cage_tets/8 refined 1:8")
    fine_iterations: int = Field(3, ge=1, description="the fine cage's share of `iterations` when cage_levels is "
                                 "2: the coarse cage runs the others at most, and the fine cage what its "
                                 "stopping test leaves of the budget, ending by `fine_tolerance`")
    cage_method: Optional[Literal["voxel", "tetwild"]] = Field(
        None, description="how the cage is built (None: voxel for enclosing, tetwild for interior)")
    hks_eigenpairs: int = Field(100, ge=2)
    hks_times: int = Field(16, ge=1)
    hks_vertices: Optional[int] = Field(2000, ge=100, description="signatures computed on copies decimated to "
                                        "about this many vertices and interpolated back (None: full resolution)")
    # --- ICP loop
    iterations: int = Field(30, ge=1, description="ICP iterations (at most: the stopping test may end them sooner)")
    auto_iterations: Optional[int] = Field(None, ge=1, description="ICP iterations (at most) when the landmarks "
                                           "are the automatic ones (null: iterations): they are 1-4 % of the "
                                           "diagonal off, so once they have faded closest points need more "
                                           "iterations to place the surface than a landmark file leaves them")
    rounds: int = Field(1, ge=1, description="Algorithm 2 rounds per ICP iteration")
    step_gap: float = Field(1e-2, gt=0, lt=1, description="the relative optimality gap at which each step's "
                            "interior point stops, with its relative dual residual at step_gap/100 (solver ipm "
                            "or active; the solvers' own defaults are 1e-7 and 1e-8): the next iteration "
                            "matches again, so a closer step moves the map little; the primal residual, and so "
                            "the bounds, keep the solver's own tolerance")
    tolerance: float = Field(3e-3, ge=0, description="the cage's iterations (the coarse cage's with cage_levels "
                             "2; the fine cage's end by fine_tolerance) stop once the schedule is complete "
                             "and for `patience` iterations the mean closest-point distance has come within this "
                             "(relative) of its least value, or above it")
    fine_tolerance: float = Field(1e-2, ge=0, description="the stopping test's tolerance on the fine cage "
                                  "(cage_levels 2): a fine iteration costs several coarse ones, so it must gain "
                                  "more to be worth running")
    patience: int = Field(3, ge=1, description="iterations in a row without an improvement of `tolerance` that end "
                          "a cage's iterations")
    lambda_fit: float = Field(1.0, gt=0)
    lambda_smooth: float = Field(1e-4, ge=0, description="aaap weight")
    hks_weights: bool = True
    reject_distance: Optional[float] = Field(None, gt=0, description="drop pairs farther than this many median distances")
    reject_angle: Optional[float] = Field(None, gt=0, le=180, description="drop pairs whose normals differ more (degrees)")
    # --- bsi-ICP: k^(n) = 1 + nΔ up to k_max
    k_max: float = Field(2.5, gt=1.0, description="> 1: k = 1 is the alignment stage, a rigid map")
    delta: float = Field(0.1, gt=0)
    fold_repair: int = Field(4, ge=0, le=10, description="bsi: rounds after the loop that re-solve the last step "
                             "with the bound of the tets under new surface folds tightened toward 1 (0: off)")
    fold_tightening: float = Field(0.5, gt=0, lt=1, description="bsi: round r of the fold repair bounds the "
                                   "tets under folds by 1 + (k − 1)·fold_tightening^r (docs/guarantee.md)")
    # --- baseline: λ_r^(n) = λ_r^max / δ^n down to λ_r^min
    lambda_r_max: float = Field(0.1, gt=0)
    lambda_r_min: float = Field(5e-4, gt=0)
    delta_r: float = Field(1.3, gt=1.0)
    # --- landmarks
    landmarks: Optional[str] = None
    landmark_weight: float = Field(1.0, ge=0)
    landmark_decay: float = Field(0.9, gt=0, le=1.0, description="weight factor per iteration")
    auto_correspondences: bool = Field(True, description="without a landmark file, for a mesh target: the "
                                       "geodesically consistent matches of an intrinsic functional map (mesh.fmap) "
                                       "guide the first iterations as landmarks (weighted by their confidence, fading "
                                       "like a file's) and give an alignment hypothesis")
    auto_landmarks: int = Field(200, ge=3, description="anchors of the automatic map's geodesic test (farthest "
                                "point sampling); the consistent ones become the landmarks")
    auto_landmark_trim: Optional[float] = Field(None, gt=1.0, description="from the iteration where the "
                                                "schedule ends (bsi: k = k_max) on, an automatic landmark whose "
                                                "residual exceeds this many times the median one and 2 % of the "
                                                "target's diagonal is left out of that iteration (null: keep all)")
    auto_vertices: int = Field(1500, ge=100, description="the automatic map runs on copies of S and T decimated "
                               "to about this many vertices")
    # --- solver
    solver: str = "active"
    seed: int = Field(0, ge=0, le=2**32 - 1)

    def loop_iterations(self, automatic_landmarks: bool) -> int:
        """The ICP iterations (at most) of a run: ``auto_iterations`` where it is set and the
        landmarks are the automatic ones, else ``iterations``."""
        return self.auto_iterations if automatic_landmarks and self.auto_iterations is not None else self.iterations

    @model_validator(mode="after")
    def _check(self):
        if self.lambda_r_min > self.lambda_r_max:
            raise ValueError(f"lambda_r_min ({self.lambda_r_min}) must not exceed lambda_r_max ({self.lambda_r_max})")
        return self
