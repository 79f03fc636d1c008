"""The study definition: one YAML file per study, validated into frozen pydantic models.

A study is data, not code: the file declares the conditions, the trials of each phase, the
questionnaires and the texts a participant reads. :func:`load_study` turns YAML into a
:class:`StudyDefinition` or raises :class:`StudyDefinitionError`, whose message names the field
path of every problem (``teleop.trials[2].goal: ...``), so an experimenter can fix the file.

A study names its task (``task: goal-nav-2d``, the default, or ``task: plant-watering``). What a layout's
start, goal and subgoals are, which axes a participant may own, the policy variants and the pace are the
task's: they are checked against its module (``policies.tasks``), imported when a study is first validated, so
that importing this package stays framework-free. Coordinates are the task's (metres on its plane); for the
default task the workspace is ``[-1, 1]^2`` and the arena the robot can physically reach ``[-2, 2]^2``.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import os
import re
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal, get_args
from urllib.parse import urlsplit

import yaml
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    SerializerFunctionWrapHandler,
    StringConstraints,
    ValidationError,
    ValidatorFunctionWrapHandler,
    model_serializer,
    model_validator,
)

from study.analysis_plan import AnalysisPlan, plan_problems

if TYPE_CHECKING:
    from policies.tasks import Task

Condition = Literal["naive", "ioda", "always-project", "ioda-mean", "ioda-follow"]
CONDITIONS: tuple[Condition, ...] = ("naive", "ioda", "always-project")
"""The paper's conditions, the demo's; a study may list the ``ioda-…`` variants beyond the paper too."""
PolicyVariant = str
"""A training variant of the study's task (``exit-penalty``, ``return-first``; ``spill-stop``, ``upright-only``)."""
Axis = str
"""An action axis of the study's task."""
AXES: tuple[Axis, ...] = ("x", "y")
"""The default task's axes."""
DEFAULT_TASK = "goal-nav-2d"
"""The task of a study that names none (``policies.tasks.DEFAULT_TASK``; repeated so this module imports no task)."""
TlxSubscaleName = Literal["mental", "physical", "temporal", "performance", "effort", "frustration"]
WORKSPACE = 1.0
"""Half-width of the default task's square workspace, the one its policies were trained in."""
ARENA = 2.0
"""Half-width of the square the default task's robot can reach."""
TLX_MIN, TLX_MAX, TLX_STEP = 0, 100, 5

# The raw NASA-TLX wording of Hart & Staveland (1988): subscale -> (title, question).
TLX_SUBSCALES: dict[TlxSubscaleName, tuple[str, str]] = {
    "mental": ("Mental demand", "How mentally demanding was the task?"),
    "physical": ("Physical demand", "How physically demanding was the task?"),
    "temporal": ("Temporal demand", "How hurried or rushed was the pace of the task?"),
    "performance": ("Performance", "How successful were you in accomplishing what you were asked to do?"),
    "effort": ("Effort", "How hard did you have to work to accomplish your level of performance?"),
    "frustration": ("Frustration", "How insecure, discouraged, irritated, stressed, and annoyed were you?"),
}


class StudyDefinitionError(ValueError):
    """A study file that cannot be used; ``problems`` holds ``(field path, message)`` pairs."""

    def __init__(self, problems: list[tuple[str, str]], source: str | None = None) -> None:
        self.problems = problems
        self.source = source
        head = f"invalid study definition{f' ({source})' if source else ''}"
        lines = [f"{path}: {msg}" for path, msg in problems]
        super().__init__(f"{head}: {lines[0]}" if len(lines) == 1 else "\n  ".join([f"{head}:", *lines]))


class _Located(ValueError):
    """A cross-field problem raised by a model validator, carrying paths relative to that model."""

    def __init__(self, problems: list[tuple[tuple[str | int, ...], str]]) -> None:
        super().__init__("; ".join(f"{_path(loc)}: {msg}" for loc, msg in problems))
        self.problems = problems


_TASK: ContextVar[Task | None] = ContextVar("study_task", default=None)
"""The task of the study being validated: its layouts, axes and variants are checked against it."""


def task_named(name: str) -> Task:
    """The registered task of that name (``policies.tasks``, imported on first use); ValueError naming the tasks."""
    from policies.tasks import task_named as lookup

    return lookup(name)


@contextmanager
def _validating(name: object) -> Iterator[None]:
    try:
        task = task_named(name) if isinstance(name, str) else None
    except ValueError:
        task = None  # the task field reports it
    token = _TASK.set(task)
    try:
        yield
    finally:
        _TASK.reset(token)


def _task() -> Task | None:
    return _TASK.get()


def _unique(values: tuple[str, ...]) -> tuple[str, ...]:
    if not values:
        raise ValueError("needs at least one entry")
    dup = sorted({v for v in values if values.count(v) > 1})
    if dup:
        raise ValueError(f"duplicate entries: {', '.join(dup)}")
    return values


def _user_axes(axes: tuple[str, ...]) -> tuple[str, ...]:
    task = _task()
    problems = task.user_axis_problems(axes) if task is not None else []
    if problems:
        raise _Located(list(problems))
    return axes


def _known_task(name: str) -> str:
    task_named(name)  # raises, naming the tasks there are
    return name


def _variant(name: str) -> str:
    task = _task()
    if task is not None and name not in task.variants:
        raise ValueError(f"unknown variant {name!r} of {task.name}; expected one of {', '.join(task.variants)}")
    return name


def _matching(pattern: str, what: str) -> AfterValidator:
    def check(text: str) -> str:
        if not re.fullmatch(pattern, text):
            raise ValueError(f"must be {what}, got {text!r}")
        return text

    return AfterValidator(check)


Coord = Annotated[float, Field(allow_inf_nan=False)]
Vector = tuple[Coord, ...]
"""Finite numbers: a start, goal or subgoal, whose length and bounds the study's task checks."""
Unit = Annotated[float, Field(ge=-1.0, le=1.0, allow_inf_nan=False)]
Text = Annotated[str, StringConstraints(strip_whitespace=True, min_length=1)]
ItemId = Annotated[str, _matching(r"[a-z][a-z0-9_]{0,39}", "a lowercase letter then up to 39 of a-z, 0-9, _")]
Slug = Annotated[str, _matching(r"(?=.{3,64}$)[a-z0-9]+(-[a-z0-9]+)*", "3-64 of a-z, 0-9 and single inner hyphens")]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Familiarisation(_Model):
    """Autonomous rollouts the participant watches; together they are the participant's history D."""

    rollouts: int = Field(10, ge=1, le=500)
    """How many rollouts the participant watches."""
    seed: int = Field(0, ge=0)
    """Seed from which the rollouts' starts and goals are drawn (the same for every participant)."""
    playback_speed: float = Field(1.0, gt=0.0, le=10.0)
    """Multiple of the study's pace at which rollouts are animated (1.0: as fast as the robot moves when steered)."""
    min_steps: int = Field(10, ge=1, le=150)
    """Only rollouts of D at least this many steps long are drawn: one that starts at its goal shows nothing."""
    show_trails: bool = True
    """Whether the robot leaves a trail of where it went."""


class Layout(_Model):
    """A task layout: where the robot starts, the subgoals of the novel task in order, and the goal.

    What each is, is the task's: ``[x, y]`` points for goal navigation, whose goal lies inside the workspace; for
    plant watering a start ``[x, y]`` or ``[x, y, tilt]``, and flower pots ``[x, y]`` or ``[x, y, litres]``.
    """

    start: Vector
    goal: Vector
    subgoals: tuple[Vector, ...] = ()

    PRACTICE: ClassVar[bool] = False
    """The practice try's layouts show only what the participant has seen (the task says what that is)."""

    @model_validator(mode="after")
    def _fits_the_task(self) -> Layout:
        task = _task()
        if task is not None:
            problems = task.layout_problems(self.start, self.goal, self.subgoals, practice=self.PRACTICE)
            if problems:
                raise _Located(list(problems))
        return self


class PracticeTrial(Layout):
    """A short free-steering try before the first recorded block: logged as practice, never analysed.

    The robot's policy drives its axes as in the familiarisation rollouts (no imagined states), and the
    whole layout lies inside the workspace, so the practice shows nothing the participant has not seen.
    """

    PRACTICE: ClassVar[bool] = True
    time_limit_s: float = Field(15.0, gt=0.0, le=120.0)


class PredictionTrial(Layout):
    """The robot stands at ``start``; the participant predicts where it is after ``steps_ahead`` steps."""

    user_command: dict[Axis, Unit]
    """The participant's control value on each of their axes, as they are told it."""

    @model_validator(mode="after")
    def _known_axes(self) -> PredictionTrial:
        task = _task()
        unknown = [a for a in self.user_command if task is not None and a not in task.axis_names]
        if unknown:
            names = ", ".join(task.axis_names) if task is not None else ""
            raise _Located([(("user_command", a), f"unknown axis {a!r}; the task's axes are {names}") for a in unknown])
        return self
    steps_ahead: int = Field(10, ge=1, le=200)
    condition: Literal["naive", "ioda", "always-project", "each"] = "each"
    """The condition whose policy moves the robot; ``each`` repeats the trial once per condition."""
    show_outcome: bool = True
    """Whether the true outcome is shown after the click."""


class Teleop(_Model):
    """Partitioned-control trials; every layout is run once in each condition block."""

    trials: tuple[Layout, ...] = Field(min_length=1)
    time_limit_s: float = Field(30.0, gt=0.0, le=600.0)
    countdown_s: float = Field(3.0, ge=0.0, le=30.0)
    practice: PracticeTrial | None = None
    """A practice try of the controls after the teleop instructions, before the first block."""


class Pace(_Model):
    """How fast the task runs. The control rate stays the study's; the robot's speed sets the distance per tick."""

    robot_speed: float = Field(1.0, ge=0.1, le=2.0, allow_inf_nan=False)
    """Metres per second at full command, on every axis: the participant's and the policy's alike."""


Word = Annotated[str, StringConstraints(strip_whitespace=True, min_length=1, max_length=40)]


class Vocabulary(_Model):
    """The words every page, the panel and the scene use for the task's things (one vocabulary throughout)."""

    subgoal: Word = "checkpoint"
    """What a subgoal is called ("checkpoint"); numbered in the scene when a layout has several."""
    subgoals: Word | None = None
    """Its plural; default: the singular plus "s"."""
    goal: Word = "goal"

    @property
    def subgoal_plural(self) -> str:
        return self.subgoals or f"{self.subgoal}s"


class LikertItem(_Model):
    """A Likert item answered with an integer from 1 to ``points``."""

    kind: Literal["likert"]
    id: ItemId
    prompt: Text
    points: Literal[5, 7] = 7
    low: Text = "Strongly disagree"
    high: Text = "Strongly agree"
    reverse: bool = False
    """Reverse-coded (agreeing means less of the construct): scored ``points + 1 − answer`` in composite scales."""


class NasaTlxItem(_Model):
    """Raw NASA-TLX (no pairwise weighting); expands to its six subscales, ids ``<id>.<subscale>``."""

    kind: Literal["nasa_tlx"]
    id: ItemId = "tlx"

    def subscales(self) -> tuple[TlxSubscale, ...]:
        """The six subscale questions, each answered 0-100 in steps of 5."""
        return tuple(
            TlxSubscale(id=f"{self.id}.{name}", subscale=name, title=title, prompt=prompt)
            for name, (title, prompt) in TLX_SUBSCALES.items()
        )


class TlxSubscale(_Model):
    """One expanded NASA-TLX subscale (not written in YAML; made by :meth:`NasaTlxItem.subscales`)."""

    kind: Literal["tlx_subscale"] = "tlx_subscale"
    id: str
    subscale: TlxSubscaleName
    title: str
    prompt: str

    @property
    def anchors(self) -> tuple[str, str]:
        """Labels of the 0 and 100 ends; performance runs from good to bad, as in the original."""
        return ("Perfect", "Failure") if self.subscale == "performance" else ("Very low", "Very high")


class TextItem(_Model):
    """A free-text answer of at most ``max_length`` characters."""

    kind: Literal["text"]
    id: ItemId
    prompt: Text
    max_length: int = Field(1000, ge=1, le=10_000)


Item = Annotated[LikertItem | NasaTlxItem | TextItem, Field(discriminator="kind")]
Question = LikertItem | TlxSubscale | TextItem
"""What a participant answers: an item, with NASA-TLX expanded to its subscales."""


def expand_items(items: tuple[Item, ...]) -> tuple[Question, ...]:
    """The questions of a questionnaire in order, NASA-TLX items expanded to their six subscales."""
    return tuple(q for item in items for q in (item.subscales() if isinstance(item, NasaTlxItem) else (item,)))


def _check_ids(items: tuple[Item, ...]) -> tuple[Item, ...]:
    seen: dict[str, int] = {}
    problems: list[tuple[tuple[str | int, ...], str]] = []
    for i, item in enumerate(items):
        if item.id in seen:
            problems.append(((i, "id"), f"duplicate item id {item.id!r} (first used by item [{seen[item.id]}])"))
        seen.setdefault(item.id, i)
    if problems:
        raise _Located(problems)
    return items


Items = Annotated[tuple[Item, ...], AfterValidator(_check_ids)]


class Questionnaires(_Model):
    """Questionnaires after each condition block and at the very end."""

    after_block: Items = ()
    final: Items = ()


class Instructions(_Model):
    """Markdown shown before each phase, written for a lay participant."""

    familiarisation: Text
    prediction: Text
    teleop: Text


class Completion(_Model):
    """How a participant proves completion: a code to paste, or a redirect (Prolific style); exactly one."""

    code: Annotated[str, _matching(r"[A-Za-z0-9_-]{1,64}", "1-64 of A-Z, a-z, 0-9, _, -")] | None = None
    redirect_url: str | None = None

    @model_validator(mode="after")
    def _exactly_one(self) -> Completion:
        if (self.code is None) == (self.redirect_url is None):
            raise ValueError("give exactly one of 'code' or 'redirect_url'")
        url = urlsplit(self.redirect_url or "https://ok")
        if url.scheme not in ("http", "https") or not url.netloc:
            raise _Located([(("redirect_url",), "must be an absolute http(s) URL")])
        return self


class StudyDefinition(_Model):
    """A whole within-subjects study, as declared in its YAML file."""

    slug: Slug
    """URL-safe identifier used in the join link."""
    title: Text
    description: str = ""
    task: Annotated[str, AfterValidator(_known_task)] = DEFAULT_TASK
    """The task the study runs (``policies.tasks``): its env, policies, layouts, scripted user and measures."""
    conditions: Annotated[tuple[Condition, ...], AfterValidator(_unique)]
    policy_variant: Annotated[PolicyVariant, AfterValidator(_variant)]
    user_axes: Annotated[tuple[Axis, ...], AfterValidator(_unique), AfterValidator(_user_axes)] = ("x",)
    """Axes the participant controls (default: the task's); the policy controls the rest, so not all of them."""
    familiarisation: Familiarisation = Familiarisation()
    predictions: tuple[PredictionTrial, ...] = ()
    teleop: Teleop
    control_rate_hz: int = Field(20, ge=1, le=60)
    pace: Pace = Pace()
    vocabulary: Vocabulary = Vocabulary()
    questionnaires: Questionnaires = Questionnaires()
    consent: Text
    instructions: Instructions
    completion: Completion
    analysis: AnalysisPlan | None = None
    """The hypotheses the analysis tests first (see :mod:`study.analysis_plan`); without it all is exploratory."""

    @model_validator(mode="wrap")
    @classmethod
    def _in_its_task(cls, data: Any, handler: ValidatorFunctionWrapHandler) -> StudyDefinition:
        """Validate with the study's task in force (layouts, axes, variant), its defaults filled in first."""
        name = data.get("task", DEFAULT_TASK) if isinstance(data, Mapping) else DEFAULT_TASK
        with _validating(name):
            task = _task()
            if task is not None and isinstance(data, Mapping):
                data = dict(data)
                data.setdefault("user_axes", list(task.default_user_axes))
                if isinstance(data.get("pace", {}), Mapping):
                    data["pace"] = {"robot_speed": task.robot_speed, **data.get("pace", {})}
            return handler(data)  # type: ignore[no-any-return]

    @model_serializer(mode="wrap")
    def _dump(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        # A study of the default task dumps (and hashes) as it did before studies named their task.
        out: dict[str, Any] = handler(self)
        if out.get("task") == DEFAULT_TASK:
            out.pop("task")
        return out

    @model_validator(mode="after")
    def _cross_check(self) -> StudyDefinition:
        problems: list[tuple[tuple[str | int, ...], str]] = []
        for i, trial in enumerate(self.predictions):
            if trial.condition != "each" and trial.condition not in self.conditions:
                problems.append((("predictions", i, "condition"), f"{trial.condition!r} is not a study condition"))
            want = ", ".join(self.user_axes)
            for axis in trial.user_command:
                if axis not in self.user_axes:
                    where = ("predictions", i, "user_command", axis)
                    problems.append((where, f"the policy drives {axis}; the participant's axes are {want}"))
            if not set(self.user_axes) <= set(trial.user_command):
                problems.append((("predictions", i, "user_command"), f"needs exactly the user axes ({want})"))
        task = task_named(self.task)
        lo, hi = task.step_bounds
        if not lo <= self.step_length <= hi:
            problems.append(
                (
                    ("pace", "robot_speed"),
                    f"{self.pace.robot_speed:g} m/s at {self.control_rate_hz} Hz is {self.step_length:.4g} m a tick; "
                    f"keep it within {lo:g}-{hi:g} m (the policies were trained at {task.trained_step:g})",
                )
            )
        problems += [(("analysis", *loc), msg) for loc, msg in plan_problems(self)]
        if problems:
            raise _Located(problems)
        return self

    @property
    def step_length(self) -> float:
        """Metres the robot moves per control tick at full command, from the study's pace."""
        return self.pace.robot_speed / self.control_rate_hz

    def to_yaml(self) -> str:
        """The normalised definition (defaults filled in) as YAML that :func:`load_study` reads back."""
        data = self.model_dump(mode="json")
        return yaml.dump(data, Dumper=_Dumper, default_flow_style=None, sort_keys=False, allow_unicode=True, width=100)

    @property
    def sha256(self) -> str:
        """Hex digest of the normalised definition; equal files up to formatting and defaults hash equal."""
        text = json.dumps(self.model_dump(mode="json"), sort_keys=True, separators=(",", ":"), ensure_ascii=False)
        return hashlib.sha256(text.encode()).hexdigest()


def load_study(source: str | os.PathLike[str] | Mapping[str, Any]) -> StudyDefinition:
    """Read and validate a study.

    Args:
        source: a path (``Path``, or a one-line string ending in ``.yaml``/``.yml``), YAML text, or an
            already parsed mapping.

    Raises:
        StudyDefinitionError: the file is missing, is not YAML, or does not validate; every problem is named.
    """
    name = None
    if isinstance(source, os.PathLike) or (isinstance(source, str) and _looks_like_path(source)):
        name = str(source)
        try:
            source = Path(source).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise StudyDefinitionError([("<file>", f"cannot read: {exc}")], name) from None
    if isinstance(source, str):
        try:
            data = yaml.load(source, Loader=_StrictLoader)  # a SafeLoader subclass, so no arbitrary objects
        except yaml.MarkedYAMLError as exc:
            mark = exc.problem_mark
            where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "<yaml>"
            raise StudyDefinitionError([(where, f"malformed YAML: {exc.problem or exc}")], name) from None
        except yaml.YAMLError as exc:
            raise StudyDefinitionError([("<yaml>", f"malformed YAML: {exc}")], name) from None
        except RecursionError:  # "[[[[…": PyYAML's composer recurses once per level of nesting
            raise StudyDefinitionError([("<yaml>", "malformed YAML: nested too deeply")], name) from None
    else:
        data = source
    if not isinstance(data, Mapping):
        got = "an empty document" if data is None else f"a {type(data).__name__}"
        raise StudyDefinitionError([("<study>", f"must be a mapping of fields, got {got}")], name)
    try:
        return StudyDefinition.model_validate(data)
    except ValidationError as exc:
        raise StudyDefinitionError(_problems(exc), name) from None


def _looks_like_path(text: str) -> bool:
    # one-line YAML such as "slug: a.yaml" is text, not a path
    return "\n" not in text and ": " not in text and text.strip().lower().endswith((".yaml", ".yml"))


def _path(loc: tuple[str | int, ...]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else f".{part}" if out else str(part)
    return out or "<study>"


_TAGS = {"likert", "nasa_tlx", "text"}


def _problems(exc: ValidationError) -> list[tuple[str, str]]:
    problems: list[tuple[str, str]] = []
    for err in exc.errors():
        raw: tuple[str | int, ...] = tuple(err["loc"])
        # pydantic puts the union tag and a "[key]" marker in the loc; neither is a field the author wrote
        loc = tuple(p for i, p in enumerate(raw) if p != "[key]" and not (p in _TAGS and isinstance(raw[i - 1], int)))
        located = err.get("ctx", {}).get("error")
        if isinstance(located, _Located):
            problems += [(_path(loc + rel), msg) for rel, msg in located.problems]
        elif err["type"] in ("union_tag_invalid", "union_tag_not_found"):
            problems.append((_path((*loc, "kind")), f"must be one of: {', '.join(sorted(_TAGS))}"))
        elif err["type"] == "extra_forbidden":
            problems.append((_path(loc), _unknown_field(raw)))
        else:
            msg = err["msg"].removeprefix("Value error, ").replace("valid tuple", "list").replace("Tuple", "List")
            problems.append((_path(loc), f"invalid key: {msg}" if "[key]" in raw else msg))
    return problems


def _unknown_field(loc: tuple[str | int, ...]) -> str:
    models: list[type[BaseModel]] = [StudyDefinition]
    for part in loc[:-1]:
        if isinstance(part, int):
            continue
        tagged = [m for m in models if "kind" in m.model_fields and part in get_args(m.model_fields["kind"].annotation)]
        fields = [m.model_fields[part].annotation for m in models if part in m.model_fields]
        models = tagged or [m for f in fields for m in _models_in(f)]
    allowed = sorted({n for m in models for n in m.model_fields if n != "kind"})
    close = difflib.get_close_matches(str(loc[-1]), allowed, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else f"; expected one of: {', '.join(allowed)}" if allowed else ""
    return f"unknown field{hint}"


def _models_in(tp: Any) -> list[type[BaseModel]]:
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return [tp]
    return [m for arg in get_args(tp) for m in _models_in(arg)]


class _StrictLoader(yaml.SafeLoader):
    """SafeLoader that refuses duplicate keys, which PyYAML would silently resolve to the last one."""


def _mapping(loader: _StrictLoader, node: yaml.MappingNode) -> dict[Any, Any]:
    seen: set[Any] = set()
    for key_node, _ in node.value:
        if key_node.tag == "tag:yaml.org,2002:merge":
            continue  # '<<: *anchor' keys may be overridden on purpose
        key = loader.construct_object(key_node)
        if isinstance(key, str | int | float | bool):  # anything else is refused below, with its position
            if key in seen:
                raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
            seen.add(key)
    return loader.construct_mapping(node)


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping)


class _Dumper(yaml.SafeDumper):
    """Writes multi-line text (consent, instructions) as readable block scalars."""


def _str(dumper: yaml.SafeDumper, text: str) -> yaml.ScalarNode:
    return dumper.represent_scalar("tag:yaml.org,2002:str", text, style="|" if "\n" in text else None)


_Dumper.add_representer(str, _str)
_Dumper.add_representer(tuple, yaml.SafeDumper.represent_list)
