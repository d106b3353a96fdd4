"""3-D face reconstruction from photos and the impression priors built from it.

Public surface::

    from crowdgen.reconstruct import reconstruct, load_priors
    result = reconstruct(photo_rgb_uint8)        # .face, .theta, .pose, .residual_px, .texture_coverage
    priors = load_priors()                       # per-type normal priors over θ (CC BY-NC-SA 4.0 data)
"""
from crowdgen.reconstruct.fit import (DEFAULT_ATTRIBUTES, Pose, ReconstructionResult, Reconstructor, detect_landmarks,
                                      reconstruct, with_hair_length)
from crowdgen.reconstruct.priors import load_priors as _load


def load_priors(path=None):
    """The shipped impression priors (see :mod:`crowdgen.reconstruct.priors`)."""

    return _load(path)


__all__ = ["DEFAULT_ATTRIBUTES", "Pose", "ReconstructionResult", "Reconstructor", "detect_landmarks",
           "load_priors", "reconstruct", "with_hair_length"]
