"""Face similarity metric (stage 3): ``Cs = ‖G(I_θ) − G(I_i)‖ / G_max`` on dlib descriptors.

Public surface::

    from crowdgen.similarity import SimilarityCost, identity_distance, load_reference
    cs = SimilarityCost(descriptor_of_input)      # G_max from the shipped reference renders
    cs(descriptor_of_candidate)                   # 0 = same image, ~1 = as far as the farthest reference
"""
from crowdgen.similarity.metric import (
    REFERENCE_PATH, ReferenceSet, SimilarityCost, identity_distance, landmarks_digest, load_checked_npz,
    load_reference, model_fingerprint, save_checked_npz,
)

__all__ = ["REFERENCE_PATH", "ReferenceSet", "SimilarityCost", "identity_distance", "landmarks_digest", "load_checked_npz",
           "load_reference", "model_fingerprint", "save_checked_npz"]
