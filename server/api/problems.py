"""What every refusal looks like, for the OpenAPI schema: ``{"detail": "<one sentence>"}``, plus what a field needs.

The routes' ``responses=`` come from here, so the schema lists every status a client can get (401 without the
admin token, 404 for a study or participant that is not there, 409 for a session step that does not fit, 413,
415, 422, 503) with the body it really has. A client generated from the schema is never surprised.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel


class Problem(BaseModel):
    """A refused request: one sentence that names the problem."""

    detail: str


class FieldProblems(Problem):
    """A request whose fields do not validate: the sentence, and every ``[field path, message]``."""

    problems: list[list[str]] = []


class AnswerProblem(FieldProblems):
    """A questionnaire answer that does not fit: the sentence, and the item it names (if it is one)."""

    item: str | None = None


def _r(description: str, model: type[BaseModel] = Problem) -> dict[str, Any]:
    return {"model": model, "description": description}


UNAUTHORISED = {401: _r("No admin token, or a wrong one: `Authorization: Bearer <ADMIN_TOKEN>`")}
NO_STUDY = {404: _r("No study with this slug")}
NO_PARTICIPANT = {404: _r("No participant with this id")}
BAD_FIELDS = {422: _r("A field does not validate; `problems` names each", FieldProblems)}
UNAVAILABLE = {503: _r("The database does not answer; retry shortly (`Retry-After`)")}
SESSION = {
    401: _r("No participant token, or one that is unknown or withdrawn"),
    403: _r("Consent from a join link whose Prolific ID already joined in another browser"),
    404: _r("The study of the join link no longer exists"),
    409: _r("The request does not fit the participant's step (a stale tab): the page reloads the state"),
    410: _r("The session expired after a long pause; its seat went to someone else"),
}
BODY = {413: _r("The body is larger than 1 MB")}
STUDY_UPLOAD = {
    200: {"description": "The same definition was already installed: nothing was created"},
    409: _r("The slug exists with another definition"),
    415: _r("Not application/yaml, text/yaml, text/plain or application/json"),
    **BAD_FIELDS,
    **BODY,
}


def field_problems(errors: list[dict[str, Any]]) -> dict[str, Any]:
    """FastAPI's validation errors as a :class:`FieldProblems` body (``query.status: Input should be …``)."""
    problems = [[".".join(str(p) for p in e.get("loc", ())), str(e.get("msg", "invalid"))] for e in errors]
    first = f"{problems[0][0]}: {problems[0][1]}" if problems else "the request does not validate"
    return {"detail": first, "problems": problems}
