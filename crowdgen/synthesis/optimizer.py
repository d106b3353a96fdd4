"""Data-driven MCMC with simulated annealing (the paper's "Face Synthesis by Optimization").

State: θ plus the accumulated β of every attribute (so attribute ranges stay
bounded: the total β of an attribute never leaves [−1, 1]). Moves:

* **Region-Move** (probability α): a region r from the per-type edit statistics,
  an attribute a of r uniformly, β ~ U(−1, 1): ``θ' = θ + (β_a' − β_a) Δθ_a``. A share
  ``guided`` of them instead draws the attribute and the sign of its step in proportion to
  the gain the target types measurably get from it (:mod:`crowdgen.synthesis.sensitivity`),
  and steps β by U(0.3, 1) that way.
* **Expression-Move** (probability ``expression_rate``, when the resting-expression channel
  is on): one channel of the resting expression (:data:`~crowdgen.face.expressions.RESTING_CHANNELS`)
  moved by U(−0.25, 0.25), kept in [0, its bound] and the channels' sum under ``expression_total``.
* **Prior-Move** (1 − α): region r as above, its geometry block drawn from the
  target type's normal prior fitted on reconstructed annotated faces, as an offset
  from the character's own macro θ: ``v_r' = v_r(macro) + z − μ_all``,
  ``z ~ N(μ_type, (s·σ_type)²)``, μ_all the mean offset of all annotated faces
  (t_r is kept: the photo-derived texture priors paste photo hair and background
  into faces).

Acceptance is Metropolis, ``min(1, exp(−(C' − C)/t))``; t starts at ``t0`` and
drops by ``t_step`` every ``t_every`` iterations down to ``t_min``; the run stops
when the total cost changed by less than ``stop_tolerance`` (relative) over the
last ``stop_window`` iterations, or after ``max_iterations``.

The paper's baseline sampler picks one attribute uniformly and resets it to a
random value, with the same cost and budget.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from crowdgen.errors import ValueRangeError
from crowdgen.face.regions import REGIONS


@dataclass(frozen=True)
class SynthesisConfig:
    alpha: float = 0.8  # probability of Region-Move (else Prior-Move), the paper's value
    region_smoothing: float = 0.05  # share of uniform region choice mixed in, so no region is never tried
    prior_scale: float = 1.0  # Prior-Move draws with this multiple of the type's SD
    # The paper's schedule: t0 = 1, −0.05 every 10 iterations. Its shape is kept, scaled by
    # t_scale: our costs change by ~0.01–0.1 between neighbouring faces, and at t ≈ 1 the
    # chain would accept almost every uphill move and drift away from the input.
    t0: float = 1.0
    t_step: float = 0.05
    t_every: int = 10
    t_min: float = 0.01  # floor (before scaling), so exp(−ΔC/t) stays defined
    t_scale: float = 0.05
    stop_window: int = 20
    stop_tolerance: float = 0.05
    min_iterations: int = 50  # the stop rule is checked from here on (see docs/optimizer.md)
    max_iterations: int = 150
    beta_range: float = 1.0  # |accumulated β| per attribute
    plausibility_weight: float = 1.0  # μ of the penalty that keeps faces inside the population
    plausibility_bound: float = 2.5  # |θ_i| (population SDs) beyond which the penalty grows
    plausibility_quantile: float = 0.99  # population quantile of each region's ‖θ_b‖ beyond which it grows
    sampler: str = "data-driven"  # or "baseline"
    render_resolution: int = 224
    # a parametric input face starts from its macro θ plus the photographic demographic offset
    # of its gender, age and ethnicity, shape only (crowdgen.reconstruct.priors; docs/impressions.md)
    photo_demographics: bool = True
    expression_rate: float = 0.3  # share of Expression-Moves when the resting expression is on
    expression_total: float = 1.5  # bound on the sum of the resting-expression weights
    views: int = 3  # renders an evaluation averages (crowdgen.synthesis.evaluator.VIEW_PATTERN)
    # delayed acceptance: a proposal is read on the front view first and on every view only if it
    # passes there (the chain's target stays the all-views cost). Off: it saved ~20 % of the CPU
    # time per iteration but accepted less, so chains ran longer (docs/optimizer.md)
    screening: bool = False
    landmarks: str = "detected"  # or "mesh": projected vertices instead of landmarks found on the image
    agreement_spread: float = 0.5  # member SDs of disagreement taken off the ensemble's mean change
    retries: int = 2  # extra rounds (from the best state, other seeds) when the level is not reached
    # Region-Move may also propose the named photo skin directions (skin age; beard shadow for men).
    # Off: on the held-out benchmark faces they cost first-rank share (docs/performance.md)
    photo_directions: bool = False
    guided: float = 0.7  # share of Region- and Expression-Moves drawn from the measured sensitivity
    # a target type should also rise this much (SD) more than every type not asked for; None: off
    specificity_margin: float | None = 0.75
    scalp_limit_mm: float | None = 10.0  # how far the skin under the hair may move (scalp_penalty); None: off
    seam_limit: float | None = 3.0  # colour step (8-bit) an edit may make across region borders (seam_penalty)
    # identity distance (dlib descriptor, front view) beyond which the result stops being the same person
    # in the cost's eyes (limit_penalty; dlib's convention is < 0.6); None: off
    identity_limit: float | None = 0.55

    def __post_init__(self):
        if not 0.0 <= self.alpha <= 1.0:
            raise ValueRangeError(f"alpha must be in [0, 1], got {self.alpha}")
        if self.max_iterations < 1 or self.max_iterations > 5000:
            raise ValueRangeError(f"max_iterations must be in [1, 5000], got {self.max_iterations}")
        if not 0.0 < self.prior_scale <= 3.0:
            raise ValueRangeError(f"prior_scale must be in (0, 3], got {self.prior_scale}")
        if self.t_min <= 0 or self.t0 <= 0 or self.t_scale <= 0:
            raise ValueRangeError("temperatures must be > 0")
        if not 0.5 <= self.plausibility_quantile < 1.0:
            raise ValueRangeError(f"plausibility_quantile must be in [0.5, 1), got {self.plausibility_quantile}")
        if not 0.0 <= self.expression_rate < 1.0:
            raise ValueRangeError(f"expression_rate must be in [0, 1), got {self.expression_rate}")
        if not 0.0 <= self.expression_total <= 3.0:
            raise ValueRangeError(f"expression_total must be in [0, 3], got {self.expression_total}")
        if not 1 <= self.views <= 4:
            raise ValueRangeError(f"views must be between 1 and 4, got {self.views}")
        if not isinstance(self.screening, bool):
            raise ValueRangeError(f"screening must be true or false, got {self.screening!r}")
        if self.landmarks not in ("detected", "mesh"):
            raise ValueRangeError(f"landmarks must be 'detected' or 'mesh', got {self.landmarks!r}")
        if not 0.0 <= self.guided <= 1.0:
            raise ValueRangeError(f"guided must be in [0, 1], got {self.guided}")
        if not isinstance(self.photo_directions, bool):
            raise ValueRangeError(f"photo_directions must be true or false, got {self.photo_directions!r}")
        if not 0 <= self.retries <= 5:
            raise ValueRangeError(f"retries must be between 0 and 5, got {self.retries}")
        if self.identity_limit is not None and not 0.0 < self.identity_limit <= 2.0:
            raise ValueRangeError(f"identity_limit must be in (0, 2] or None, got {self.identity_limit}")
        if self.sampler not in ("data-driven", "baseline"):
            raise ValueRangeError(f"sampler must be 'data-driven' or 'baseline', got {self.sampler!r}")

    def to_dict(self) -> dict:
        return asdict(self)


def temperature(iteration: int, config: SynthesisConfig) -> float:
    t = max(config.t_min, config.t0 - config.t_step * (iteration // config.t_every))
    return t * config.t_scale


def should_stop(trace: list[float], iteration: int, config: SynthesisConfig) -> bool:
    if iteration + 1 >= config.max_iterations:
        return True
    if iteration + 1 < max(config.min_iterations, config.stop_window + 1):
        return False
    old, new = trace[-config.stop_window - 1], trace[-1]
    return abs(new - old) <= config.stop_tolerance * max(abs(old), 1e-9)


def plausibility_penalty(theta: np.ndarray, bound, block_bound=None, components: int | None = None) -> float:
    """How far θ lies outside the population of plausible faces (0 inside).

    ``100 × mean_i max(0, |θ_i| − bound_i)²`` over the coordinates (``bound`` a number
    or a per-coordinate array, in population SDs), plus, with ``block_bound`` (16,),
    ``100 × mean_b max(0, ‖θ_b‖ − block_bound_b)²`` over the 16 blocks of ``components``
    values: a caricature pushes many coordinates of a region to 2 SD at once and stays
    inside every per-coordinate bound, but not inside the region's norm."""
    excess = np.clip(np.abs(theta) - bound, 0.0, None)
    penalty = float((excess**2).mean() * 100.0)
    if block_bound is not None:
        norms = np.linalg.norm(np.asarray(theta).reshape(-1, components), axis=1)
        penalty += float((np.clip(norms - block_bound, 0.0, None) ** 2).mean() * 100.0)
    return penalty


#: Texture attributes that paint facial hair. The classifiers read them as male, so on a woman
#: they are a shortcut to the impressions photographed men carry (hostile, confident), not a
#: face a person would see as hostile: synthesis does not add them to women (a user may still set
#: them, e.g. as a locked attribute or in the input face).
FACIAL_HAIR_ATTRIBUTES = ("tex-moustache-shadow-more", "tex-beard-shadow-more", "tex-jaw-stubble-more",
                          "tex-photo-beard-more")
#: How much of each (in β units) the optimiser may add before the penalty starts.
FACIAL_HAIR_TOLERANCE = 0.1


#: Attributes the search never proposes: the skin's tone is part of who the character is, and a
#: search that darkened or lightened it to raise an impression would be learning the raters' biases
#: (a user may still set it, as for any attribute).
UNSEARCHED_ATTRIBUTES = ("tex-photo-tone-more", "tex-photo-tone-less")


def searched_attributes(model, photo_directions: bool = False) -> list[str]:
    """The attributes a search may move: the model's base attributes and, with ``photo_directions``
    (:attr:`SynthesisConfig.photo_directions`), the named photo directions, never
    :data:`UNSEARCHED_ATTRIBUTES`."""
    names = model.attribute_names if photo_directions else model.base_attribute_names
    return [n for n in names if n not in UNSEARCHED_ATTRIBUTES]


def sex_bound_attributes(model, gender: float, searched=None) -> list[str]:
    """The attributes a character of ``gender`` may not gain: facial hair for women, none for men
    (among ``searched``, default :func:`searched_attributes`)."""
    searched = set(searched_attributes(model) if searched is None else searched)
    return [] if gender >= 0.5 else [n for n in FACIAL_HAIR_ATTRIBUTES if n in searched]


def unproposed_attributes(model, gender: float, searched=None) -> list[str]:
    """The attributes Region-Move and the baseline sampler do not propose for a character of
    ``gender``: those outside ``searched`` (default :func:`searched_attributes`) and the sex-bound ones."""
    searched = set(searched_attributes(model) if searched is None else searched)
    return [n for n in model.attribute_names if n not in searched] + sex_bound_attributes(model, gender, searched)


def sex_bound_directions(model, gender: float, searched=None) -> np.ndarray:
    """(K, D) rows ``Δθ_a / ‖Δθ_a‖²`` of :func:`sex_bound_attributes`: ``(θ − θ_input) @ row``
    is the β the change adds."""
    rows = [model.attribute_delta_theta(n) for n in sex_bound_attributes(model, gender, searched)]
    return np.array([r / max(float(r @ r), 1e-12) for r in rows]).reshape(len(rows), model.theta_size)


def sex_bound_penalty(theta: np.ndarray, theta_input: np.ndarray, directions: np.ndarray,
                      tolerance: float = FACIAL_HAIR_TOLERANCE) -> float:
    """``100 × Σ_a max(0, β_a − tolerance)²`` of what θ adds along ``directions`` beyond the input
    (0 where nothing is added or something is removed)."""
    if len(directions) == 0:
        return 0.0
    added = directions @ (np.asarray(theta) - np.asarray(theta_input))
    return float((np.clip(added - tolerance, 0.0, None) ** 2).sum() * 100.0)


#: Height above the eyes (decimetres) from which the skin counts as scalp: under the hair, unseen by
#: the scorers, yet it carries the character's hair.
SCALP_ABOVE_EYES_DM = 0.6


def scalp_rows(model, vertices: np.ndarray) -> np.ndarray:
    """Skin vertices of a head (decimetres) higher than :data:`SCALP_ABOVE_EYES_DM` above its eyes."""
    eyes = np.concatenate([model.arrays["eye_left_vertices"], model.arrays["eye_right_vertices"]])
    eye_y = float(np.asarray(vertices)[eyes, 1].mean())
    return np.flatnonzero((model.part == 0) & (np.asarray(vertices)[:, 1] > eye_y + SCALP_ABOVE_EYES_DM))


def scalp_penalty(vertices: np.ndarray, start: np.ndarray, rows: np.ndarray, limit_mm: float | None) -> float:
    """``100 × max(0, d / limit − 1)²`` with ``d`` the largest displacement (mm) of the scalp ``rows``
    from ``start``: the scorers cannot see the scalp, so only this keeps a search from reshaping the
    skull under the hair (which then no longer fits it). 0 within the limit or without one."""
    if limit_mm is None or not len(rows):
        return 0.0
    d = float(np.linalg.norm(np.asarray(vertices)[rows] - np.asarray(start)[rows], axis=1).max()) * 100.0
    return limit_penalty(d, limit_mm)


def limit_penalty(value: float, limit: float | None) -> float:
    """``100 × max(0, value / limit − 1)²``: 0 within the limit or without one, then steeply more
    than any impression gain (the bounds on scalp, seams and identity). The identity bound applies
    it to the identity distance of the result's descriptor to the input's: λ·Cs trades identity
    for impression smoothly, so alone it lets a strong pull carry a face past dlib's same-person
    line (0.6)."""
    if limit is None:
        return 0.0
    return 100.0 * max(0.0, float(value) / limit - 1.0) ** 2


#: Share of the region-border texel pairs whose step :func:`seam_penalty` reads (the largest 2 %).
SEAM_QUANTILE = 0.98


def seam_operator(model) -> np.ndarray:
    """(3·K, texture half of θ) the map from a change of θ's texture blocks to the colour step
    (8-bit) it makes between the K pairs of atlas-adjacent texels of different regions: each
    region's block changes its own texels only, so an edit can draw its region's border."""
    tm = model.texel_map
    size = tm.size
    lookup = np.full(size * size, -1)
    lookup[tm.flat_index] = np.arange(tm.n_texels)
    rows, cols = np.divmod(tm.flat_index, size)
    pairs = []
    for dr, dc in ((0, 1), (1, 0)):
        ok = (rows + dr < size) & (cols + dc < size)
        q = lookup[((rows + dr) * size + cols + dc)[ok]]
        p = np.flatnonzero(ok)
        keep = (q >= 0) & (tm.region[p] != tm.region[np.maximum(q, 0)])
        pairs.append(np.stack([p[keep], q[keep]], axis=1))
    pairs = np.concatenate(pairs)
    m = model.n_components
    op = np.zeros((len(pairs), 3, len(REGIONS) * m))
    for r in range(len(REGIONS)):
        idx, _, basis, sd = model.texture_blocks[r]
        where = np.full(tm.n_texels, -1)
        where[idx] = np.arange(len(idx))
        comp = (basis * sd).reshape(len(idx), 3, m)      # texel colour per unit of each coefficient
        for side, sign in ((0, 1.0), (1, -1.0)):
            sel = where[pairs[:, side]] >= 0
            op[sel, :, r * m:(r + 1) * m] += sign * comp[where[pairs[sel, side]]]
    return (op * 255.0).reshape(-1, len(REGIONS) * m)


def seam_penalty(theta: np.ndarray, theta_start: np.ndarray, operator: np.ndarray, limit: float | None) -> float:
    """``100 × max(0, q / limit − 1)²`` with ``q`` the :data:`SEAM_QUANTILE` of the colour steps
    (8-bit) the texture change from ``theta_start`` makes across region borders: the scorers barely
    see a faint border, a person does. 0 within the limit or without one."""
    if limit is None or not len(operator):
        return 0.0
    half = operator.shape[1]
    delta = np.asarray(theta)[-half:] - np.asarray(theta_start)[-half:]
    if not np.any(delta):
        return 0.0
    step = np.abs(operator @ delta)
    q = float(np.partition(step, int(SEAM_QUANTILE * (len(step) - 1)))[int(SEAM_QUANTILE * (len(step) - 1))])
    return limit_penalty(q, limit)


def block_norm_bounds(model, theta_input: np.ndarray, quantile: float = 0.99) -> np.ndarray:
    """Per block of θ, the ``quantile`` of ‖θ_b‖ over the PCA population (‖θ_b‖² ~ χ² with
    as many degrees of freedom as the block has live components), raised to the input's own
    norm so that a face is never punished for where it starts."""
    from scipy.stats import chi2

    m = model.n_components
    live = model.live_components()
    bound = np.sqrt(chi2.ppf(quantile, np.maximum(live, 1)))
    return np.maximum(bound, np.linalg.norm(np.asarray(theta_input).reshape(-1, m), axis=1))


@dataclass
class Proposal:
    theta: np.ndarray
    betas: np.ndarray
    changed_regions: tuple[int, ...]  # regions whose texture block changed
    move: str
    expression: np.ndarray  # (C,) resting-expression weights


class MoveSampler:
    """Proposes θ' from θ (data-driven or baseline)."""

    def __init__(self, delta_theta: np.ndarray, attribute_region: np.ndarray, region_probs: np.ndarray,
                 priors, target_weights: dict[str, float], components: int, config: SynthesisConfig,
                 movable: np.ndarray, prior_base: np.ndarray | None = None, proposable: np.ndarray | None = None,
                 expression_bounds: np.ndarray | None = None, guide: tuple[np.ndarray, np.ndarray] | None = None):
        self.delta = delta_theta  # (A, 640)
        self.region_of = attribute_region  # (A,)
        self.region_probs = region_probs  # (8,)
        self.priors = priors
        # θ the drawn offsets are added to (the input's macro identity); without it no Prior-Move
        self.prior_base = prior_base
        if priors is not None and prior_base is None:
            raise ValueError("Prior-Move needs prior_base, the θ its offsets are added to")
        self.types = list(target_weights)
        self.type_p = np.array(list(target_weights.values()))
        self.m = components
        self.config = config
        self.movable = movable  # (A,) bool: not locked
        # attributes Region-Move and the baseline pick from: the movable ones, less any the
        # character may not gain (sex_bound_attributes); Prior-Move is barred only by locks
        self.pickable = movable if proposable is None else movable & proposable
        self.by_region = [np.flatnonzero((attribute_region == r) & self.pickable) for r in range(len(region_probs))]
        n_regions = len(region_probs)
        mixed = (1 - config.region_smoothing) * region_probs + config.region_smoothing / n_regions
        p = mixed * np.array([len(a) > 0 for a in self.by_region])
        self.region_probs = p / p.sum()
        half = len(region_probs) * components
        # the regions whose texture block each attribute changes (a named photo direction: all)
        blocks = np.abs(delta_theta[:, half:]).reshape(len(delta_theta), n_regions, components).sum(axis=2) > 0
        self.texture_regions = [tuple(int(r) for r in np.flatnonzero(row)) for row in blocks]
        self.is_texture = blocks.any(axis=1)
        self.prior_regions = np.array([not np.any((attribute_region == r) & ~movable)
                                       for r in range(len(region_probs))])
        # per channel of the resting expression, its largest weight (no channels: the channel is off)
        self.expression_bounds = np.zeros(0) if expression_bounds is None else np.asarray(expression_bounds, float)
        # the measured gains of the target: (A, 2) per attribute and step sign (+, −), (C,) per channel
        self.attribute_odds = self.channel_odds = None
        if guide is not None:
            gain = np.clip(np.asarray(guide[0], dtype=np.float64), 0.0, None) * self.pickable[:, None]
            self.attribute_odds = gain.ravel() / gain.sum() if gain.sum() > 0 else None
            if len(self.expression_bounds):
                c = np.clip(np.asarray(guide[1], dtype=np.float64), 0.0, None)
                self.channel_odds = c / c.sum() if c.sum() > 0 else None

    @classmethod
    def from_model(cls, model, region_probs: np.ndarray, priors, target_weights: dict[str, float],
                   config: SynthesisConfig, movable: np.ndarray | None = None, **kwargs) -> "MoveSampler":
        """A sampler over ``model``'s attributes (its Δθ table and each attribute's region); ``movable``
        defaults to every attribute; the keyword arguments are the constructor's."""
        region_of = np.array([s.region_index for s in model.attributes])
        movable = np.ones(len(region_of), dtype=bool) if movable is None else np.asarray(movable, dtype=bool)
        return cls(model.delta_theta_table, region_of, region_probs, priors, target_weights, model.n_components,
                   config, movable, **kwargs)

    def propose(self, theta: np.ndarray, betas: np.ndarray, expression: np.ndarray, rng: np.random.Generator
                ) -> Proposal:
        """θ', β' and the resting expression of one move from the state (θ, β, expression)."""
        if self.config.sampler != "baseline" and len(self.expression_bounds) and \
                rng.uniform() < self.config.expression_rate:
            return self._expression_move(theta, betas, expression, rng)
        p = self._propose(theta, betas, rng)
        p.expression = expression
        return p

    def _expression_move(self, theta, betas, expression, rng) -> Proposal:
        e = expression.copy()
        if self.channel_odds is not None and rng.uniform() < self.config.guided:
            c = int(rng.choice(len(self.channel_odds), p=self.channel_odds))
            step = rng.uniform(0.05, 0.3)
        else:
            c = int(rng.integers(len(self.expression_bounds)))
            step = rng.uniform(-0.25, 0.25)
        e[c] = float(np.clip(e[c] + step, 0.0, self.expression_bounds[c]))
        total = e.sum()
        if total > self.config.expression_total:  # the face stays at rest: take the excess off this channel
            e[c] = max(0.0, e[c] - (total - self.config.expression_total))
        return Proposal(theta, betas, (), "expression", e)

    def _propose(self, theta: np.ndarray, betas: np.ndarray, rng: np.random.Generator) -> Proposal:
        if self.config.sampler == "baseline":
            return self._reset_attribute(theta, betas, rng)
        if self.priors is not None and rng.uniform() >= self.config.alpha:
            proposal = self._prior_move(theta, betas, rng)
            if proposal is not None:
                return proposal
        return self._region_move(theta, betas, rng)

    def _apply(self, theta, betas, a, new_beta, move) -> Proposal:
        lim = self.config.beta_range
        new_beta = float(np.clip(new_beta, -lim, lim))
        theta2 = theta + (new_beta - betas[a]) * self.delta[a]
        betas2 = betas.copy()
        betas2[a] = new_beta
        # only texture attributes change texels; geometry moves need no texture decode
        changed = self.texture_regions[a]
        return Proposal(theta2, betas2, changed, move, np.zeros(0))

    def _region_move(self, theta, betas, rng) -> Proposal:
        if self.attribute_odds is not None and rng.uniform() < self.config.guided:
            k = int(rng.choice(len(self.attribute_odds), p=self.attribute_odds))
            a, sign = k // 2, 1.0 if k % 2 == 0 else -1.0
            return self._apply(theta, betas, a, betas[a] + sign * rng.uniform(0.3, 1.0), "region")
        r = rng.choice(len(self.region_probs), p=self.region_probs)
        a = int(rng.choice(self.by_region[r]))
        return self._apply(theta, betas, a, betas[a] + rng.uniform(-1.0, 1.0), "region")

    def _reset_attribute(self, theta, betas, rng) -> Proposal:
        a = int(rng.choice(np.flatnonzero(self.pickable)))
        return self._apply(theta, betas, a, rng.uniform(-1.0, 1.0), "baseline")

    def _prior_move(self, theta, betas, rng) -> Proposal | None:
        p = self.region_probs * self.prior_regions
        if p.sum() <= 0:
            return None
        r = int(rng.choice(len(p), p=p / p.sum()))
        t = self.types[int(rng.choice(len(self.types), p=self.type_p))]
        # Only the geometry block is drawn. The texture priors come from photo textures
        # sampled onto reconstructed heads; drawn into a region they pasted hair and
        # background strands onto faces, which the classifier then rewarded. The draw is an
        # offset from the character's macro θ: absolute blocks carry another face's sex, age
        # and head height and tore the seams between regions.
        block = slice(r * self.m, (r + 1) * self.m)
        theta2 = theta.copy()
        # The mean offset of all annotated faces is taken out: it is the systematic difference
        # between MakeHuman's macro faces and the photographed ones (plus fitting bias), and
        # drawn in it pulled every face toward the average photo instead of toward the type.
        name = REGIONS[r]
        z = self.priors.sample_offset(t, name, rng, part="v", scale=self.config.prior_scale)
        theta2[block] = self.prior_base[block] + z - self.priors.offset_mean(None, name, "v")
        betas2 = betas.copy()
        betas2[(self.region_of == r) & ~self.is_texture] = 0.0  # the region's shape was replaced
        return Proposal(theta2, betas2, (), "prior", np.zeros(0))
