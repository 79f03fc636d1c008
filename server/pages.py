"""HTML for the participant: the session shell, one fragment per step, and the message pages.

Everything a participant reads passes through :func:`html.escape` here; study texts are a small,
safe markdown subset (:func:`render_markdown`), never raw HTML. Pages and fragments are rendered
from the same state dictionary that ``GET /api/session`` returns, so the page and the API agree.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from functools import cache
from html import escape
from pathlib import Path
from string import Template
from typing import Any

from server.scene.tasks.base import SCENE_LINES
from study.definition import TLX_MAX, TLX_MIN, TLX_STEP, LikertItem, Question, TlxSubscale, Vocabulary
from study.plan import ConsentPage, InstructionPage, PlanStep

ASSETS = Path(__file__).resolve().parents[1] / "frontend_assets"
PAGES = ASSETS / "pages"
WITHDRAWN = "**You have withdrawn from this study.** Your data has been deleted."
"""What a withdrawn participant's scene says, whichever instance withdrew them."""
PAUSED_PAGE = PAGES / "paused.html"
"""The "paused for a moment" page: nginx's while no instance answers, the app's while its database does not."""
STATIC = ASSETS / "static"
SCENE_PHASES = frozenset({"familiarisation", "prediction", "practice", "teleop"})
DEFAULT_WORDS = Vocabulary()
_HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")
_BULLET = re.compile(r"^\s{0,3}[-*+]\s+(.*)$")
_NUMBERED = re.compile(r"^\s{0,3}\d{1,9}[.)]\s+(.*)$")
_BOLD = re.compile(r"\*\*(?=\S)(.+?)(?<=\S)\*\*|__(?=\S)(.+?)(?<=\S)__")
_EM = re.compile(r"(?<![*\w])\*(?=\S)(.+?)(?<=\S)\*(?![*\w])|(?<![_\w])_(?=\S)(.+?)(?<=\S)_(?![_\w])")


def _inline(text: str) -> str:
    # Escape first: the only tags in the output are the <strong>/<em> added below.
    out = _BOLD.sub(lambda m: f"<strong>{m[1] or m[2]}</strong>", escape(text.strip()))
    return _EM.sub(lambda m: f"<em>{m[1] or m[2]}</em>", out)


def render_markdown(text: str) -> str:
    """Render the markdown subset of study texts: headings, paragraphs, bold, italics, lists.

    Headings are shifted so the text's highest level becomes ``h2`` (the page owns the one ``h1``).
    """
    lines = text.replace("\r\n", "\n").split("\n")
    levels = [len(m[1]) for m in map(_HEADING.match, lines) if m]
    shift = 2 - min(levels, default=2)
    out: list[str] = []
    para: list[str] = []
    items: list[str] = []
    list_tag = ""

    def flush() -> None:
        nonlocal list_tag
        if para:
            out.append(f"<p>{_inline(' '.join(para))}</p>")
            para.clear()
        if items:
            out.append(f"<{list_tag}>" + "".join(f"<li>{_inline(i)}</li>" for i in items) + f"</{list_tag}>")
            items.clear()
            list_tag = ""

    for line in lines:
        heading, bullet, numbered = _HEADING.match(line), _BULLET.match(line), _NUMBERED.match(line)
        if not line.strip():
            flush()
        elif heading:
            flush()
            level = min(6, max(2, len(heading[1]) + shift))
            out.append(f"<h{level}>{_inline(heading[2])}</h{level}>")
        elif bullet or numbered:
            tag = "ul" if bullet else "ol"
            if para or (items and tag != list_tag):
                flush()
            list_tag = tag
            items.append((bullet or numbered)[1])  # type: ignore[index]
        elif items and line.startswith((" ", "\t")):
            items[-1] += " " + line.strip()  # a wrapped list item
        else:
            if items:
                flush()
            para.append(line.strip())
    flush()
    return "\n".join(out)


# -- what each step says -------------------------------------------------------------------------
def _question(q: Question) -> dict[str, Any]:
    out: dict[str, Any] = {"id": q.id, "kind": q.kind, "prompt": q.prompt}
    if isinstance(q, LikertItem):
        return {**out, "points": q.points, "anchors": [q.low, q.high]}
    if isinstance(q, TlxSubscale):
        return {**out, "title": q.title, "anchors": list(q.anchors), "min": TLX_MIN, "max": TLX_MAX, "step": TLX_STEP}
    return {**out, "max_length": q.max_length}


def page_content(
    step: PlanStep,
    questions: Sequence[Question] = (),
    vocabulary: Vocabulary = DEFAULT_WORDS,
    scene_lines: Mapping[str, str] = SCENE_LINES,
) -> dict[str, Any]:
    """The texts and questions of a step, as the API returns them; blind labels only, never a condition.

    ``scene_lines``: the line above the scene in each scene phase, the study's task's (its renderer's).
    """
    payload = step.payload
    if isinstance(payload, ConsentPage | InstructionPage):
        heading = "Information and consent" if step.phase == "consent" else "Instructions"
        return {"heading": heading, "markdown": payload.text, "html": render_markdown(payload.text)}
    if step.phase in SCENE_PHASES:
        line = scene_lines[step.phase].format(goal=vocabulary.goal, subgoal=vocabulary.subgoal)
        return {"heading": step.progress, "instruction": line}
    if step.phase in ("questionnaire", "final_questionnaire"):
        final = step.phase == "final_questionnaire"
        about = "the whole study" if final else f"{step.label}, the robot you just worked with"
        return {
            "heading": "Final questions" if final else f"Questions about {step.label}",
            "intro": f"Please answer each question about {about}. There are no right or wrong answers.",
            "submit": "Submit and finish" if final else "Submit answers",
            "items": [_question(q) for q in questions],
        }
    return {"heading": "Thank you!", "message": "You have completed the study. Thank you for taking part."}


def ended_content(declined: bool) -> dict[str, Any]:
    """What a participant who declined consent, or whose session was closed, is told."""
    if declined:
        return {
            "heading": "You chose not to take part",
            "message": "Thank you for considering our study. Nothing about you will be used.",
        }
    return {
        "heading": "This session has ended",
        "message": "This session was closed and cannot be continued. If you think this is a mistake, "
        "please contact the researchers.",
    }


@cache
def _template(name: str) -> Template:
    return Template((PAGES / name).read_text(encoding="utf-8"))


def dom_id(item_id: str) -> str:
    """An element id for a questionnaire item (``tlx.mental`` -> ``q-tlx--mental``; ids never hold ``-``)."""
    return "q-" + item_id.replace(".", "--")


# -- step fragments ------------------------------------------------------------------------------
def _section(state: Mapping[str, Any], body: str, extra_class: str = "") -> str:
    page, classes = state["page"], f"step {extra_class}".strip()
    return (
        f'<section class="{classes}" data-phase="{escape(state["phase"])}" data-offset="{state["offset"]}" '
        f'aria-labelledby="step-title">\n<h1 id="step-title" tabindex="-1">{escape(page["heading"])}</h1>\n'
        f"{body}\n</section>"
    )


def _consent(state: Mapping[str, Any]) -> str:
    return _section(
        state,
        f'<div class="prose">{state["page"]["html"]}</div>\n'
        '<div class="actions" id="consent-actions">'
        '<button type="button" class="primary" data-action="consent">I agree</button>'
        '<button type="button" class="secondary" data-action="ask-decline">I do not agree</button></div>\n'
        # The safe choice comes first and takes the focus, so a double Enter does not end the study.
        '<div class="confirm" id="decline-confirm" role="group" aria-labelledby="decline-question" hidden>'
        '<p id="decline-question">Are you sure you do not want to take part? Nothing about you will be used.</p>'
        '<button type="button" class="primary" data-action="cancel-decline">No, go back</button>'
        '<button type="button" class="secondary" data-action="decline">Yes, I do not want to take part</button></div>',
    )


def _instructions(state: Mapping[str, Any]) -> str:
    return _section(
        state,
        f'<div class="prose">{state["page"]["html"]}</div>\n'
        '<div class="actions"><button type="button" class="primary" data-action="continue">Continue</button></div>',
    )


def _scene(state: Mapping[str, Any]) -> str:
    # The iframe gets its src from the script, after the token is in localStorage for the scene.
    return _section(
        state,
        f'<p id="scene-instruction" class="instruction">{escape(state["page"]["instruction"])}</p>\n'
        '<div class="scene-frame"><iframe id="scene" data-scene title="Task scene: the robot on the plane" '
        'allow="fullscreen"></iframe></div>',
        "scene-step",
    )


def _radio(name: str, input_id: str, value: int, text: str) -> str:
    return (
        f'<span class="choice"><input type="radio" id="{input_id}" name="{escape(name)}" value="{value}">'
        f'<label for="{input_id}">{text}</label></span>'
    )


def _item(item: Mapping[str, Any], number: int) -> str:
    qid, name, kind = dom_id(item["id"]), item["id"], item["kind"]
    err = f'<p class="error" id="{qid}-error" data-error-for="{escape(name)}"></p>'
    if kind == "text":
        limit = int(item["max_length"])
        return (
            f'<div class="item text-item" id="{qid}" data-item="{escape(name)}">'
            f'<label for="{qid}-input"><span class="num">{number}.</span> {escape(item["prompt"])} '
            f'<span class="optional">(optional)</span></label>'
            f'<textarea id="{qid}-input" name="{escape(name)}" maxlength="{limit}" rows="5" '
            f'aria-describedby="{qid}-hint {qid}-error"></textarea>'
            f'<p class="hint" id="{qid}-hint">Up to {limit} characters.</p>{err}</div>'
        )
    low, high = (escape(a) for a in item["anchors"])
    if kind == "likert":
        values = range(1, int(item["points"]) + 1)
        legend = escape(item["prompt"])
    else:  # a NASA-TLX subscale: 0-100 in steps of 5, the 21 marks of the paper form
        values = range(int(item["min"]), int(item["max"]) + 1, int(item["step"]))
        legend = f'<span class="tlx-title">{escape(item["title"])}:</span> {escape(item["prompt"])}'
    first, last = values[0], values[-1]
    anchors = f'<p class="anchors" id="{qid}-anchors"><span>{first} = {low}</span><span>{last} = {high}</span></p>'
    choices = "".join(
        _radio(
            name,
            f"{qid}-{v}",
            v,
            f"{v}"
            + (f'<span class="sr-only"> ({low})</span>' if v == first else "")
            + (f'<span class="sr-only"> ({high})</span>' if v == last else ""),
        )
        for v in values
    )
    return (
        f'<fieldset class="item {"likert" if kind == "likert" else "tlx"}" id="{qid}" data-item="{escape(name)}" '
        f'aria-describedby="{qid}-anchors {qid}-error">'
        f'<legend><span class="num">{number}.</span> {legend}</legend>{anchors}'
        f'<div class="scale" data-points="{len(values)}">{choices}</div>{err}</fieldset>'
    )


def _questionnaire(state: Mapping[str, Any]) -> str:
    page = state["page"]
    items = "\n".join(_item(item, n) for n, item in enumerate(page["items"], start=1))
    return _section(
        state,
        f'<p class="intro">{escape(page["intro"])}</p>\n'
        f'<form id="questionnaire" novalidate aria-describedby="step-title">\n{items}\n'
        f'<div class="actions"><button type="submit" class="primary">{escape(page["submit"])}</button></div></form>',
    )


def _done(state: Mapping[str, Any]) -> str:
    completion = state.get("completion") or {}
    body = f'<p class="lead">{escape(state["page"]["message"])}</p>'
    if completion.get("code"):
        body += (
            '<p id="code-label">Your completion code:</p>'
            f'<p class="code" id="completion-code" aria-labelledby="code-label">{escape(completion["code"])}</p>'
            '<div class="actions"><button type="button" class="primary" data-action="copy" '
            'aria-describedby="completion-code">Copy the code</button></div>'
            "<p>Paste it where the study asks for it. You can then close this page.</p>"
        )
    elif completion.get("redirect_url"):
        url = escape(completion["redirect_url"])
        body += (
            "<p>You will be taken back automatically in a few seconds.</p>"
            f'<p><a class="button primary" id="redirect-link" href="{url}" data-redirect>'
            "Continue to confirm your completion</a></p>"
        )
    return _section(state, body)


def _ended(state: Mapping[str, Any]) -> str:
    return _section(state, f'<p class="lead">{escape(state["page"]["message"])}</p><p>You can close this page.</p>')


_VIEWS = {
    "consent": _consent,
    "instructions": _instructions,
    "questionnaire": _questionnaire,
    "final_questionnaire": _questionnaire,
    "done": _done,
    "ended": _ended,
}


def step_view(state: Mapping[str, Any]) -> str:
    """The HTML fragment that shows the state's step inside the shell's ``<main>``."""
    if state["phase"] in SCENE_PHASES:
        return _scene(state)
    return _VIEWS[state["phase"]](state)


def session_page(state: Mapping[str, Any]) -> str:
    """The participant shell: progress, the current step, and the script that keeps it current."""
    progress = state["progress"]
    return _template("session.html").substitute(
        title=escape(f"{progress['label']} · {state['study']['title']}"),
        study_title=escape(state["study"]["title"]),
        progress_text=escape(progress["text"]),
        step=progress["step"],
        steps=progress["steps"],
        phase=escape(state["phase"]),
        offset=state["offset"],
        view=step_view(state),
    )


def message_page(title: str, message: str, hint: str = "") -> str:
    """A stand-alone page for what is not a step: an unknown study, no token, a Prolific id in use."""
    return _template("message.html").substitute(
        title=escape(title), message=escape(message), hint=f'<p class="hint">{escape(hint)}</p>' if hint else ""
    )
