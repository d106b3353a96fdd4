"""Independent impression validator (stage after synthesis; never used by the search).

Reads rendered or photographed faces with features and a model family unlike the
optimiser's scorer (detected landmarks, HOG/LBP/colour/Procrustes shape, RBF
kernel ridge) fitted on the same OMI ratings, so synthesis results can be graded
by a reader they were not optimised against.  See docs/validation.md.

Public surface::

    from crowdgen.validation import load_validator, validate_records
    v = load_validator()
    v.scores(images)            # (N, 8) in validator SD units
    v.change(before, after)     # (N, 8) after - before
    validate_records(["out/"])  # one dict per synthesis / build record
"""
from crowdgen.validation.model import Validator, load_validator
from crowdgen.validation.records import summarise, validate_records

__all__ = ["Validator", "load_validator", "summarise", "validate_records"]
