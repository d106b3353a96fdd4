"""Synthesis (stage 4): data-driven MCMC face editing toward target impressions.

Public surface::

    from crowdgen.synthesis import synthesize, SynthesisConfig
    result = synthesize(face, "hostile+smart", lam=0.5, seed=7)
"""
from crowdgen.synthesis.api import SynthesisResult, resolve_input, synthesize
from crowdgen.synthesis.optimizer import SynthesisConfig
from crowdgen.synthesis.targets import parse_impressions

__all__ = ["SynthesisConfig", "SynthesisResult", "parse_impressions", "resolve_input", "synthesize"]
