"""``synthesize``: edit a face until it gives the chosen impressions, at the strength asked for.

``C(θ, e) = Σ_k w_k · Cp_k + λ · Cs(I, I_input) + μ · plausibility(θ)``

with normalised weights (Σ w_k = 1) and ``Cp_k = clip(1 − Δ_k / L_k, 0, 2)`` plus a hinge while a
type not asked for rose nearly as much: Δ_k the change of type k that the scoring ensemble agrees
on (several views, landmarks detected on the renders; population SD units), L_k the level the
strength asks of it. ``Cs`` is the normalised identity distance to the input face's render and the
penalty keeps θ inside the sampled population (μ = ``config.plausibility_weight``). ``e`` is the
resting expression, kept apart from θ. See docs/optimizer.md.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from crowdgen.datacheck import DataCheck, warn_unusable
from crowdgen.errors import CrowdgenError, ValueRangeError, check_seed
from crowdgen.face import Face, load_face_model
from crowdgen.face.expressions import (EXPRESSION_MODES, RESTING_CHANNELS, resting_bounds, resting_deltas,
                                       with_resting_expression)
from crowdgen.face.macro import Macro
from crowdgen.face.model import FaceModel, appearance_for
from crowdgen.face.signature import check_landmarks
from crowdgen.impression import IMPRESSION_TYPES
from crowdgen.impression.calibration import check_calibration
from crowdgen.impression.ensemble import agreed_change, load_ensemble
from crowdgen.reconstruct.priors import PRIORS_PATH, check_priors, load_priors
from crowdgen.render import FaceRenderer
from crowdgen.similarity import SimilarityCost, identity_distance
from crowdgen.similarity.metric import check_reference
from crowdgen.synthesis.edits import DEFAULT_EDITS, check_edits, edit_statistics, read_edits
from crowdgen.synthesis.evaluator import Evaluation, FaceEvaluator
from crowdgen.synthesis.optimizer import (MoveSampler, SynthesisConfig, block_norm_bounds, limit_penalty,
                                          plausibility_penalty, scalp_penalty, scalp_rows, searched_attributes,
                                          seam_operator, seam_penalty, sex_bound_directions, sex_bound_penalty,
                                          should_stop, temperature, unproposed_attributes)
from crowdgen.synthesis.sensitivity import check_sensitivity, load_sensitivity
from crowdgen.synthesis.targets import parse_impressions, parse_strength, type_needs

#: Slack (population SD) within which a level counts as reached: the detected landmarks move by a
#: pixel between near-identical renders.
REACHED_TOLERANCE = 0.02


@dataclass
class SynthesisResult:
    theta: np.ndarray
    vertices: np.ndarray
    texture: np.ndarray
    renders: dict[str, np.ndarray]
    impressions: dict[str, float]
    lam: float
    seed: int
    cost_trace: list[float]
    scores_before: dict[str, float]
    scores_after: dict[str, float]
    identity_distance: float
    iterations: int
    seconds: float
    input_face: Face | None
    locked: dict[str, float]
    config: SynthesisConfig
    descriptor: np.ndarray
    details: dict = field(default_factory=dict)
    appearance: object = None  # crowdgen.face.model.Appearance used for renders and export
    expression: dict = field(default_factory=dict)  # resting-expression channel → weight (not in vertices)
    reached: bool = True  # every target type rose to its level

    @property
    def shown_vertices(self) -> np.ndarray:
        """The vertices with the resting expression applied (what the renders show)."""
        if not self.expression:
            return self.vertices
        macro = self.input_face.macro if self.input_face is not None else Macro()
        return with_resting_expression(load_face_model(), self.vertices, macro, self.expression)

    def to_json(self) -> dict:
        return {
            "format": "crowdgen.synthesis/1",
            "theta": np.round(self.theta, 6).tolist(),
            "impressions": self.impressions,
            "lambda": self.lam,
            "seed": self.seed,
            "cost_trace": [round(c, 6) for c in self.cost_trace],
            "scores_before": self.scores_before,
            "scores_after": self.scores_after,
            "identity_distance": self.identity_distance,
            "iterations": self.iterations,
            "seconds": round(self.seconds, 3),
            "input_face": None if self.input_face is None else self.input_face.to_dict(),
            "locked": self.locked,
            "config": self.config.to_dict(),
            "reached": self.reached,
            **self.details,
        }


@lru_cache(maxsize=4)
def _renderer(resolution: int):
    return FaceRenderer(load_face_model(), resolution)


@lru_cache(maxsize=1)
def _edit_stats(path: str, components: int):
    if not Path(path).exists():
        return edit_statistics([], components, IMPRESSION_TYPES)
    _, records = read_edits(path)
    return edit_statistics(records, components, IMPRESSION_TYPES)


@lru_cache(maxsize=2)
def data_checks(model: FaceModel) -> tuple[DataCheck, ...]:
    """The state of every data file synthesis reads (landmarks, CG calibration, similarity reference,
    priors, default edits, sensitivity), checked once per model."""
    return (check_landmarks(model), check_calibration(model), check_reference(model), check_priors(model),
            check_edits(model), check_sensitivity(model))


def _guide(model: FaceModel, weights: dict[str, float]):
    """The target's measured gains per attribute and channel (None when the file cannot be used)."""
    check = next(c for c in data_checks(model) if c.name == "impression sensitivity")
    if not check.ok:
        return None
    return load_sensitivity().for_targets(weights, model.attribute_names, RESTING_CHANNELS)


def _priors(model: FaceModel):
    """The Prior-Move priors, or (None, why) when the shipped ones cannot be used."""
    check = next(c for c in data_checks(model) if c.name == "impression priors")
    if not check.ok:
        return None, check.problem
    return load_priors(PRIORS_PATH), "ok"


def demographic_offset(model: FaceModel, face: Face) -> np.ndarray:
    """θ offset that photographed faces of ``face``'s gender, age and ethnicity show beyond MakeHuman's
    macro (:meth:`~crowdgen.reconstruct.priors.ImpressionPriors.demographic_offset`); zeros
    when no usable priors are installed."""
    priors, _ = _priors(model)
    if priors is None or not priors.has_demographics:
        return np.zeros(model.theta_size)
    return priors.demographic_offset(face.macro.gender, face.macro.age_years, face.macro.ethnicity)


def face_theta(model: FaceModel, face: Face, photo_demographics: bool = True) -> np.ndarray:
    """θ a parametric face starts a synthesis from: its macro identity and attributes
    (:meth:`FaceModel.encode_face`) plus, with ``photo_demographics``, the photographic
    demographic offset of its gender, age and ethnicity (shape only; ``docs/impressions.md``)."""
    theta = model.encode_face(face)
    return theta + demographic_offset(model, face) if photo_demographics else theta


def prior_base(model: FaceModel, theta_input: np.ndarray, input_face: Face | None, priors,
               photo_demographics: bool = True) -> np.ndarray | None:
    """θ that Prior-Move's offsets are added to: the input's macro identity with no attributes
    (and its demographic offset, as the input has).

    For an input known only by θ (no macro), the input minus the mean offset of all
    reconstructed faces stands in for it."""
    if priors is None:
        return None
    if input_face is not None:
        return face_theta(model, replace(input_face, attributes={}), photo_demographics)
    return theta_input - priors.offset_mean(None)


def _similarity(input_descriptor: np.ndarray):
    return SimilarityCost(input_descriptor)


MAX_FACE_FILE_BYTES = 4 * 1024 * 1024  # a face.json of `crowdgen face random` is ~15 KB


def resolve_input(model: FaceModel, face, photo_demographics: bool = True) -> tuple[np.ndarray, Face | None]:
    """θ of the input: a Face, a face/synthesis JSON file, or θ itself.

    A parametric face (a Face, or a JSON file with a ``face`` but no ``theta``) is
    :func:`face_theta`; a given θ is used as it is."""
    if isinstance(face, Face):
        return face_theta(model, face, photo_demographics), face
    if isinstance(face, np.ndarray):
        model.split_theta(face)
        return face.astype(np.float64), None
    if isinstance(face, (str, Path)):
        path = Path(face)
        try:
            if path.stat().st_size > MAX_FACE_FILE_BYTES:
                raise CrowdgenError(f"face file is larger than {MAX_FACE_FILE_BYTES} bytes", where=str(path),
                                    hint="a face.json of `crowdgen face random` is about 15 KB")
            data = json.loads(path.read_bytes().decode("utf-8"))
        except OSError as exc:
            raise CrowdgenError(f"cannot read face file: {exc.strerror}", where=str(path)) from None
        except UnicodeDecodeError as exc:
            raise CrowdgenError(f"face file is not UTF-8 text (byte {exc.start})", where=str(path),
                                hint="use a face.json written by `crowdgen face random`, `face synth` or "
                                     "`reconstruct`") from None
        except json.JSONDecodeError as exc:
            raise CrowdgenError(f"face file is not valid JSON ({exc.msg}, line {exc.lineno})",
                                where=str(path)) from None
        if not isinstance(data, dict) or ("theta" not in data and "face" not in data):
            raise CrowdgenError("face file needs a 'theta' or 'face' field", where=str(path),
                                hint="use a face.json written by `crowdgen face random`, `face synth` or `reconstruct`")
        if "theta" in data:
            try:
                theta = np.asarray(data["theta"], dtype=np.float64)
            except (TypeError, ValueError):
                raise CrowdgenError("field 'theta' must be a list of numbers", where=str(path)) from None
            if theta.shape != (model.theta_size,) or not np.isfinite(theta).all():
                raise CrowdgenError(f"field 'theta' must hold {model.theta_size} finite numbers, got shape "
                                    f"{theta.shape}", where=str(path))
            parsed = _face_field(data["face"], path) if isinstance(data.get("face"), dict) else None
            return theta, parsed
        parsed = _face_field(data["face"], path)
        return face_theta(model, parsed, photo_demographics), parsed
    raise CrowdgenError(f"unsupported input face of type {type(face).__name__}")


def _face_field(value, path: Path) -> Face:
    """The ``face`` field of a face file as a :class:`Face`, with the field named on error."""
    if not isinstance(value, dict):
        raise CrowdgenError(f"field 'face' must be an object, got {type(value).__name__}", where=str(path))
    try:
        return Face.from_dict(value)
    except CrowdgenError as exc:
        raise CrowdgenError(f"field 'face': {exc.message}", where=str(path), hint=exc.hint) from None
    except (TypeError, ValueError, AttributeError) as exc:
        raise CrowdgenError(f"field 'face' is malformed ({exc})", where=str(path)) from None


@dataclass
class _State:
    """One state of the chain: θ, the attributes' accumulated β, the resting expression and its scores."""

    cost: float
    theta: np.ndarray
    betas: np.ndarray
    expression: np.ndarray
    evaluation: Evaluation
    texture: np.ndarray
    parts: dict
    screen_cost: float | None = None  # the cost read on the front view alone (delayed acceptance)


#: Sub-pixel camera shifts of the final check: the best of many noisy evaluations is biased up
#: (a chain keeps what happened to score well), so the level reached is read again on fresh renders.
VERIFY_SHIFTS = ((0.0, 0.0), (0.5, -0.5), (-0.5, 0.5))


def _verified_change(evaluator: FaceEvaluator, before: Evaluation, after: Evaluation, arrays_before, arrays_after,
                     type_index: np.ndarray, spread: float) -> np.ndarray:
    """The agreed change of the target types, averaged over renders with :data:`VERIFY_SHIFTS`;
    ``before`` and ``after`` are the evaluations of the unshifted renders, ``arrays_*`` their
    (vertices, texture) for the shifted ones."""
    framing = evaluator.framing
    changes = []
    try:
        for dx, dy in VERIFY_SHIFTS:
            if dx or dy:
                evaluator.framing = framing.shifted(dx, dy, evaluator.renderer.resolution)
                z0, z1 = evaluator.evaluate_arrays(*arrays_before).z, evaluator.evaluate_arrays(*arrays_after).z
            else:
                z0, z1 = before.z, after.z
            changes.append(agreed_change(z1, z0, spread)[type_index])
    finally:
        evaluator.framing = framing
    return np.mean(changes, axis=0)


def synthesize(face, impressions, lam: float = 0.5, seed: int = 0, locked: dict[str, float] | None = None,
               config: SynthesisConfig | None = None, *, strength=None, expression: str = "resting",
               progress=None, observe=None) -> SynthesisResult:
    """Optimise a face toward ``impressions`` at ``strength`` (see the module docstring for the cost).

    ``strength`` is a :class:`~crowdgen.synthesis.targets.Strength`, a name (``subtle``, ``clear``,
    ``strong``), a number of population SDs above the input or a percentile (``"p90"``);
    ``expression`` is ``"resting"`` (the search may also set a mild resting expression, kept
    apart from the identity) or ``"none"``. ``progress(iteration, cost)`` and
    ``observe(iteration, cost, best_cost, best_theta, best_evaluation)`` are called after every
    iteration (an exception raised in either ends the run; crowdgen studio streams ``observe``)."""
    t_start = time.perf_counter()
    config = config or SynthesisConfig()
    lam, seed = _check_arguments(lam, seed, locked, config, expression)
    strength = parse_strength(strength)
    model = load_face_model()
    weights = parse_impressions(impressions)
    unusable = warn_unusable(data_checks(model))  # loud: on stderr through the CLI, and in the result
    theta_input, input_face = resolve_input(model, face, config.photo_demographics)
    search = _Search(model, theta_input, input_face, weights, strength, expression, dict(locked or {}), lam, config)
    best, trace, stats = search.anneal(seed, progress, observe)
    return search.result(best, trace, stats, seed, unusable, time.perf_counter() - t_start)


def locked_theta(model, theta: np.ndarray, locked: dict[str, float]) -> np.ndarray:
    """θ with the locked attributes applied (``V + β·ΔV_a`` for each, in θ): where a synthesis starts."""
    theta = np.asarray(theta, dtype=np.float64).copy()
    for name, beta in locked.items():
        theta = theta + model.check_beta(name, beta) * model.attribute_delta_theta(name)
    return theta


def _check_arguments(lam, seed, locked, config, expression) -> tuple[float, int]:
    """λ and the seed as numbers, after checking every argument of :func:`synthesize` that is not parsed elsewhere."""
    try:
        lam = float(lam)
    except (TypeError, ValueError):
        raise ValueRangeError(f"λ must be a number, got {lam!r}") from None
    if not np.isfinite(lam) or lam < 0:
        raise ValueRangeError(f"λ must be ≥ 0, got {lam}")
    seed = check_seed(seed)
    if locked is not None and not isinstance(locked, dict):
        raise CrowdgenError(f"locked must be a dict attribute → β, got {type(locked).__name__}", where="locked")
    if not isinstance(config, SynthesisConfig):
        raise CrowdgenError(f"config must be a SynthesisConfig, got {type(config).__name__}", where="config")
    if expression not in EXPRESSION_MODES:
        raise CrowdgenError(f"expression must be one of {', '.join(EXPRESSION_MODES)}, got {expression!r}",
                            where="expression")
    return lam, seed


class _Search:
    """One synthesis run: what stays fixed while the chain moves (the input's evaluation, the levels
    asked for, the bounds, the move sampler) and the cost of a state."""

    def __init__(self, model: FaceModel, theta_input: np.ndarray, input_face: Face | None, weights: dict[str, float],
                 strength, expression: str, locked: dict[str, float], lam: float, config: SynthesisConfig):
        self.model, self.theta_input, self.input_face = model, theta_input, input_face
        self.weights, self.strength, self.expression_mode = weights, strength, expression
        self.locked, self.lam, self.config = locked, lam, config
        names = model.attribute_names
        index = {n: i for i, n in enumerate(names)}
        self.betas = np.zeros(len(names))
        self.theta = locked_theta(model, theta_input, locked)  # the input with the locked attributes applied
        for name, beta in locked.items():
            self.betas[index[name]] = model.check_beta(name, beta)
        movable = np.ones(len(names), dtype=bool)
        movable[[index[n] for n in locked]] = False

        self.evaluator = FaceEvaluator(model, load_ensemble(), _renderer(config.render_resolution),
                                       views=config.views, landmarks=config.landmarks)
        # hair, brows and identity cues of the character stay fixed for the whole run
        appearance = appearance_for(input_face) if input_face is not None else None
        self.evaluator.fix_framing(theta_input, appearance=appearance)
        self.v_in, self.t_in = self.evaluator.decode(theta_input)
        self.eval_input = self.evaluator.evaluate_arrays(self.v_in, self.t_in)
        self.similarity = _similarity(self.eval_input.descriptor)
        self.type_index = np.array([IMPRESSION_TYPES.index(t) for t in weights])
        self.w = np.array(list(weights.values()))
        self.levels_in = self.eval_input.levels()
        needs = type_needs(strength, weights, self.levels_in)
        self.need = np.array([needs[t] for t in weights])

        macro = input_face.macro if input_face is not None else Macro()
        self.resting = expression == "resting"
        self.expr_deltas = resting_deltas(model, macro) if self.resting else np.zeros((0, len(self.v_in), 3))
        # faces that start outside the bound are not punished for where they start
        self.bound = np.maximum(config.plausibility_bound, np.abs(theta_input))
        self.block_bound = block_norm_bounds(model, theta_input, config.plausibility_quantile)
        # a woman does not grow facial hair to read as an impression (what she starts with stays)
        gender = (input_face.macro.gender if input_face is not None
                  else model.estimate_identity(model.decode_geometry(theta_input))[0])
        searched = searched_attributes(model, config.photo_directions)
        self.sex_bound = sex_bound_directions(model, gender, searched)
        # Region-Move does not propose them
        proposable = ~np.isin(names, unproposed_attributes(model, gender, searched))
        self.theta_start = self.theta.copy()  # what a user set stays allowed
        # the skin under the hair stays where the start face has it (locked attributes included)
        self.scalp = scalp_rows(model, self.v_in)
        self.seam = seam_operator(model) if config.seam_limit is not None else np.zeros((0, model.theta_size // 2))
        self.v_start = model.decode_geometry(self.theta) if locked else self.v_in
        self.others = np.array([k for k in range(len(IMPRESSION_TYPES)) if k not in self.type_index])

        self.stats = _edit_stats(str(DEFAULT_EDITS), model.n_components)
        priors, self.priors_status = _priors(model)
        self.sampler = MoveSampler.from_model(
            model, self.stats.for_targets(weights), priors, weights, config, movable,
            prior_base=prior_base(model, theta_input, input_face, priors, config.photo_demographics),
            proposable=proposable, expression_bounds=resting_bounds() if self.resting else None,
            guide=_guide(model, weights),
        )

    def shown(self, vertices: np.ndarray, e: np.ndarray) -> np.ndarray:
        """The vertices with the resting expression ``e`` applied (the identity itself stays neutral)."""
        return vertices + np.tensordot(e, self.expr_deltas, axes=1) if len(e) else vertices

    def cost(self, ev: Evaluation, th: np.ndarray, vertices: np.ndarray) -> tuple[float, dict]:
        """The cost of a state and its parts: each type pulls until the agreed change reaches its level,
        then leaves the rest to identity; and it should rise more than any type that was not asked for
        (a friendly face that reads as humorous first was not what the user asked), by
        ``config.specificity_margin``."""
        config = self.config
        all_change = agreed_change(ev.z, self.eval_input.z, config.agreement_spread)
        change = all_change[self.type_index]
        need = self.need
        scale = np.maximum(need, 1e-9)
        cp = np.where(need > 0, np.clip(1.0 - change / scale, 0.0, 2.0), 0.0)
        if len(self.others) and config.specificity_margin is not None:
            lead = all_change[self.others].max() + config.specificity_margin - change
            cp = cp + np.where(need > 0, np.clip(lead / scale, 0.0, 1.0), 0.0)
        distance = self.similarity.distance(ev.descriptor)
        cs = distance / self.similarity.g_max
        plaus = (plausibility_penalty(th, self.bound, self.block_bound, self.model.n_components)
                 + sex_bound_penalty(th, self.theta_start, self.sex_bound)
                 + scalp_penalty(vertices, self.v_start, self.scalp, config.scalp_limit_mm)
                 + seam_penalty(th, self.theta_start, self.seam, config.seam_limit))
        identity = limit_penalty(distance, config.identity_limit)
        c = float(self.w @ cp + self.lam * cs + config.plausibility_weight * plaus + identity)
        return c, {"cp": cp, "cs": cs, "plausibility": plaus, "identity_bound": identity, "change": change}

    def first_state(self) -> _State:
        """Where the chain starts: the input itself, or the input with the locked attributes."""
        expression0 = np.zeros(len(self.expr_deltas))
        if self.locked:
            v0, t0 = self.evaluator.decode(self.theta)
            first = self.evaluator.evaluate_arrays(self.shown(v0, expression0), t0)
        else:
            v0, t0, first = self.v_in, self.t_in, self.eval_input
        cost0, parts0 = self.cost(first, self.theta, v0)
        return _State(cost0, self.theta, self.betas, expression0, first, t0, parts0)

    @property
    def screens(self) -> bool:
        """Whether steps are accepted in two stages (the front view first; SynthesisConfig.screening)."""
        return self.config.screening and self.config.views > 1

    def screen_cost(self, state: _State) -> float:
        """The state's cost read on its front view alone (the first stage of delayed acceptance)."""
        if state.screen_cost is None:
            vertices = self.model.decode_geometry(state.theta)
            screening = self.evaluator.screen(self.shown(vertices, state.expression), state.texture)
            state.screen_cost = self.cost(screening.evaluation, state.theta, vertices)[0]
        return state.screen_cost

    def step(self, state: _State, proposal, t: float, rng: np.random.Generator) -> _State | None:
        """The state a Metropolis step moves to (None: the proposal is rejected).

        With screening (delayed acceptance, Christen & Fox 2005), the proposal is first read on
        the front view alone and must pass ``min(1, exp(−ΔC₁/t))`` on that cost; only then is it
        read on every view and accepted with ``min(1, exp(−(ΔC − ΔC₁)/t))``. The two stages
        together keep the chain's target that of the all-views cost, while most rejected
        proposals cost one view instead of all."""
        evaluator = self.evaluator
        vp, tp = evaluator.decode(proposal.theta, proposal.changed_regions)
        shown = self.shown(vp, proposal.expression)
        correction, c1_new = 0.0, None
        if self.screens:
            screening = evaluator.screen(shown, tp)
            c1_new = self.cost(screening.evaluation, proposal.theta, vp)[0]
            d1 = c1_new - self.screen_cost(state)
            if d1 > 0 and rng.uniform() >= np.exp(-d1 / t):
                return None
            candidate = evaluator.complete(screening, shown, tp)
            correction = d1
        else:
            candidate = evaluator.evaluate_arrays(shown, tp)
        c_new, parts_new = self.cost(candidate, proposal.theta, vp)
        d = c_new - state.cost - correction
        if d > 0 and rng.uniform() >= np.exp(-d / t):
            return None
        return _State(c_new, proposal.theta, proposal.betas, proposal.expression, candidate, tp, parts_new, c1_new)

    def anneal(self, seed: int, progress=None, observe=None) -> tuple[_State, list[float], dict]:
        """Annealed Metropolis–Hastings over the sampler's moves; a retry (when the level is not
        reached) starts from the best state with its own seed and half the budget."""
        config, evaluator = self.config, self.evaluator
        best = self.first_state()
        stats = {"start_cost": best.cost, "moves": {"region": 0, "prior": 0, "baseline": 0, "expression": 0},
                 "accepted": 0, "iterations": 0, "rounds": []}
        trace: list[float] = []
        moves = stats["moves"]
        for round_index in range(1 + config.retries):
            if round_index and bool(np.all(best.parts["change"] >= self.need - REACHED_TOLERANCE)):
                break
            rng = np.random.default_rng(seed if round_index == 0 else [seed, 1, round_index])
            budget = config.max_iterations if round_index == 0 else max(1, config.max_iterations // 2)
            state = best
            evaluator.accept(state.texture)
            round_config = replace(config, max_iterations=budget)
            n = 0
            for n in range(budget):
                ts = time.perf_counter()
                proposal = self.sampler.propose(state.theta, state.betas, state.expression, rng)
                evaluator.timings.sampler += time.perf_counter() - ts
                moves[proposal.move] += 1
                moved = self.step(state, proposal, temperature(n, config), rng)
                if moved is not None:
                    state = moved
                    evaluator.accept(state.texture)
                    stats["accepted"] += 1
                    if state.cost < best.cost:
                        best = state
                trace.append(state.cost)
                if progress:
                    progress(stats["iterations"] + n, state.cost)
                if observe:
                    observe(stats["iterations"] + n, state.cost, best.cost, best.theta, best.evaluation)
                if should_stop(trace[len(trace) - n - 1:], n, round_config):
                    break
            stats["iterations"] += n + 1
            stats["rounds"].append({"iterations": n + 1, "best_cost": round(best.cost, 6)})
        return best, trace, stats

    def result(self, best: _State, trace: list[float], stats: dict, seed: int, unusable, seconds_so_far: float
               ) -> SynthesisResult:
        """The result record: the best state, the level reached (read again on shifted renders) and how."""
        t0 = time.perf_counter()
        model, evaluator, config, weights = self.model, self.evaluator, self.config, self.weights
        need, eval_input = self.need, self.eval_input
        vertices = model.decode_geometry(best.theta)  # the identity; the resting expression is kept apart
        shown = self.shown(vertices, best.expression)
        renders = {"front": best.evaluation.image, "input_front": eval_input.image}
        renders["three_quarter"] = evaluator.renderer.render(shown, best.texture, view="three_quarter",
                                                             framing=evaluator.framing).image
        change = _verified_change(evaluator, eval_input, best.evaluation, (self.v_in, self.t_in),
                                  (shown, best.texture), self.type_index, config.agreement_spread)
        levels = {t: {"needed": round(float(need[k]), 4), "change": round(float(change[k]), 4),
                      "change_in_search": round(float(best.parts["change"][k]), 4),
                      "reached": bool(change[k] >= need[k] - REACHED_TOLERANCE)} for k, t in enumerate(weights)}
        reached = all(v["reached"] for v in levels.values())
        expression_weights = ({name: round(float(x), 4) for name, x in zip(RESTING_CHANNELS, best.expression)
                               if x > 0} if self.resting else {})
        iterations = stats["iterations"]
        details = {
            "start_cost": stats["start_cost"],
            "best_cost": best.cost,
            "cost_parts": {"impression": float(self.w @ best.parts["cp"]), "similarity": float(best.parts["cs"]),
                           "plausibility": float(best.parts["plausibility"]),
                           "identity_bound": float(best.parts["identity_bound"])},
            "acceptance_rate": stats["accepted"] / max(iterations, 1),
            "moves": stats["moves"],
            "rounds": stats["rounds"],
            "strength": self.strength.to_json(),
            "levels": levels,
            "reached": reached,
            "shortfall": {t: round(max(0.0, v["needed"] - v["change"]), 4) for t, v in levels.items()},
            "levels_before": self.levels_in,
            "levels_after": best.evaluation.levels(),
            "expression_mode": self.expression_mode,
            "expression": expression_weights,
            "attribute_betas": {model.attribute_names[i]: round(float(b), 4) for i, b in enumerate(best.betas)
                                if b != 0.0},
            "scores_photo_before": eval_input.photo_scores(),
            "scores_photo_after": best.evaluation.photo_scores(),
            "predicted_before": {k: round(v, 2) for k, v in eval_input.predicted.items() if k in ("gender", "age")},
            "predicted_after": {k: round(v, 2) for k, v in best.evaluation.predicted.items()
                                if k in ("gender", "age")},
            "scoring": {"views": config.views, "landmarks": config.landmarks,
                        "members": list(evaluator.ensemble.names), "agreement_spread": config.agreement_spread},
            "timings": evaluator.timings.as_dict(),
            "edit_counts": self.stats.counts,
            "priors": self.priors_status,
            "data_problems": [c.to_dict() for c in unusable],
            # no accepted move lowered the cost: the result is the input (with any locked attributes)
            "unchanged": bool(np.array_equal(best.theta, self.theta_start) and not best.expression.any()),
            "theta_input": np.round(self.theta_input, 6).tolist(),
        }
        return SynthesisResult(
            theta=best.theta, vertices=vertices, texture=best.texture, renders=renders, impressions=weights,
            lam=self.lam, seed=int(seed), cost_trace=trace, scores_before=eval_input.scores(),
            scores_after=best.evaluation.scores(),
            identity_distance=float(identity_distance(best.evaluation.descriptor, eval_input.descriptor)),
            iterations=iterations, seconds=seconds_so_far + time.perf_counter() - t0, input_face=self.input_face,
            locked=self.locked, config=config, descriptor=best.evaluation.descriptor, details=details,
            appearance=evaluator.framing.appearance, expression=expression_weights, reached=reached,
        )
