"""The learned trajectory surrogate in the library: the model and its feature layout, loading a
checkpoint and inference (:mod:`metarobo.surrogate.model`), the surrogate configs
(:mod:`metarobo.surrogate.experiment`) and design sampling (:mod:`metarobo.surrogate.sampling`).
Generating data and training live in ``training/`` (an application over the library)."""

from metarobo.surrogate.experiment import DatasetConfig, Experiment, Family, family_bases, load_experiment
from metarobo.surrogate.model import (
    FeatureLayout,
    Surrogate,
    SurrogateError,
    SurrogatePredictor,
    expected_layout,
    load_surrogate,
)
from metarobo.surrogate.sampling import cosine_modes, draw_candidates, draw_family_candidates, feasible, smooth_field

__all__ = [
    "DatasetConfig",
    "Experiment",
    "Family",
    "FeatureLayout",
    "Surrogate",
    "SurrogateError",
    "SurrogatePredictor",
    "cosine_modes",
    "draw_candidates",
    "draw_family_candidates",
    "expected_layout",
    "family_bases",
    "feasible",
    "load_experiment",
    "load_surrogate",
    "smooth_field",
]
