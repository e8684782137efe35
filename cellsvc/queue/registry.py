"""Job handler registry: ``@register("type", payload=Model)`` on
``def handler(ctx, payload: Model) -> dict``.

The payload model is checked at submission (a 422 naming ``payload.<field>``) and parsed
again in the worker, so a handler receives a typed value, never a raw dict. Fields that a
resource role supplies (``resource_fields``: field -> role) may be absent from the payload.

Production registers only ``cellsvc.jobs`` (and ``CELLSVC_HANDLER_MODULES``); the queue's
test handlers live in ``tests/service/qhandlers.py`` and are never importable from an
installed service.
"""

from __future__ import annotations

import copy
import importlib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Generic, TypeVar

from pydantic import BaseModel, ValidationError, create_model

from cellsvc.errors import InvalidInput

if TYPE_CHECKING:
    from cellsvc.queue.context import JobContext

P = TypeVar("P", bound=BaseModel)
Result = dict[str, object]
Handler = Callable[["JobContext", P], Result]
# Legacy form (before typed payloads): validate(payload, resource roles) raises InvalidInput
# at submission and the handler receives the raw dict. New handlers pass ``payload=``.
Validator = Callable[[dict[str, object], set[str]], None]


class RawPayload(BaseModel):
    """Stands for "no payload model" (legacy handlers): parse() hands over the dict."""

    model_config = {"extra": "allow"}


def validation_error(exc: ValidationError, prefix: str = "") -> InvalidInput:
    """The first pydantic error as InvalidInput naming ``prefix + loc``."""
    err = exc.errors(include_url=False)[0]
    loc = ".".join(str(p) for p in err.get("loc", ()))
    fld = f"{prefix}{loc}" if loc else prefix.rstrip(".") or None
    return InvalidInput(f"{fld}: {err.get('msg')}" if fld else str(err.get("msg")),
                        field=fld, details={"errors": exc.errors(
                            include_url=False, include_input=False, include_context=False)})


def submission_model(model: type[BaseModel], optional: Iterable[str]) -> type[BaseModel]:
    """``model``'s fields (constraints included) with ``optional`` ones defaulting to None
    and without ``model``'s cross-field validators: what a payload must satisfy before the
    resources that complete it are loaded."""
    opt = set(optional)
    fields: dict[str, Any] = {}
    for name, f in model.model_fields.items():
        fi = copy.copy(f)
        ann = f.annotation
        if name in opt:
            fi.default = None
            fi.default_factory = None
            ann = ann | None  # type: ignore[operator]
        fields[name] = (ann, fi)
    return create_model(f"{model.__name__}Payload", __config__=model.model_config,
                        **fields)


def _located(model: type[BaseModel], payload: dict[str, object],
             exc: InvalidInput) -> InvalidInput:
    """An InvalidInput raised by a nested model's validator names the field relative to
    that model (``robot``); find the payload field it came from (``payload.cell.robot``)."""
    from pydantic import TypeAdapter

    for name, f in model.model_fields.items():
        if name not in payload:
            continue
        try:
            TypeAdapter(f.annotation).validate_python(payload[name])
        except InvalidInput as inner:
            sub = f"payload.{name}" + (f".{inner.field}" if inner.field else "")
            msg = inner.message.removeprefix(f"{inner.field}: ") if inner.field else \
                inner.message
            msg = msg if msg.startswith(sub) else f"{sub}: {msg}"
            return InvalidInput(msg, field=sub, details=inner.details)
        except (ValidationError, TypeError, ValueError):
            continue
    return InvalidInput(exc.message, field=f"payload.{exc.field}" if exc.field else "payload",
                        details=exc.details)


@dataclass(frozen=True)
class HandlerSpec(Generic[P]):
    job_type: str
    fn: Handler[P]
    payload: type[P]
    max_attempts: int = 3
    timeout_s: float | None = None
    # payload field -> resource role that can supply it (role or "role.<i>")
    resource_fields: Mapping[str, str] = field(default_factory=dict)
    # the complete model (resources merged in): its required fields decide which of the
    # resource fields must be present in the payload or as a role
    full_model: type[BaseModel] | None = None
    validate: Validator | None = None
    # Spawned by the service itself (child jobs, the rerun route): not submittable through
    # POST /v1/jobs, whose checks they would skip.
    internal: bool = False

    def check_roles(self, resources: Mapping[str, Mapping[str, object]]) -> None:
        """Resource roles the handler declares (``resource_fields``), each of its kind
        (role ``cell`` → kind cell, ``paths.<i>`` → path); InvalidInput naming
        ``resources.<role>``. Handlers that declare none take any (legacy)."""
        if not self.resource_fields:
            return
        declared = set(self.resource_fields.values())
        for role, ref in resources.items():
            base, _, idx = role.partition(".")
            if base not in declared or (idx and not idx.isdigit()):
                raise InvalidInput(f"resources.{role}: unknown role for a {self.job_type!r} "
                                   f"job; roles: {sorted(declared)} (list roles as "
                                   "<role>.<i>)", field=f"resources.{role}")
            want = base[:-1] if idx else base  # a list role: "paths.<i>" holds paths
            if isinstance(ref, Mapping) and want in _KINDS and ref.get("kind") != want:
                raise InvalidInput(f"resources.{role}.kind: the {role!r} role takes a "
                                   f"{want!r} resource, got {ref.get('kind')!r}",
                                   field=f"resources.{role}.kind")

    def parse(self, payload: object) -> P:
        """The typed payload, or InvalidInput naming ``payload.<field>``."""
        if not isinstance(payload, dict):
            raise InvalidInput("payload must be a JSON object", field="payload")
        if self.payload is RawPayload:
            return dict(payload)  # type: ignore[return-value]  # legacy dict handler
        try:
            return self.payload.model_validate(payload)
        except ValidationError as exc:
            raise validation_error(exc, prefix="payload.") from None
        except InvalidInput as exc:
            raise _located(self.payload, payload, exc) from None

    def check_submission(self, payload: dict[str, object], roles: set[str]) -> None:
        self.parse(payload)
        if self.validate is not None:
            self.validate(payload, roles)
        full = self.full_model
        if full is None:
            return
        for name, role in self.resource_fields.items():
            f = full.model_fields.get(name)
            supplied = any(r == role or r.startswith(role + ".") for r in roles)
            if f is not None and f.is_required() and name not in payload and not supplied:
                raise InvalidInput(f"payload.{name}: required (in the payload or as the "
                                   f"{role!r} resource)", field=f"payload.{name}")


_KINDS = ("robot", "tool", "workpiece", "cell", "path", "process")  # store.repo's kinds
_REGISTRY: dict[str, HandlerSpec[Any]] = {}
APP_HANDLERS_MODULE = "cellsvc.jobs"


def register(
    job_type: str, *, payload: type[P] | None = None, max_attempts: int = 3,
    timeout_s: float | None = None, resource_fields: Mapping[str, str] | None = None,
    full_model: type[BaseModel] | None = None, validate: Validator | None = None,
    internal: bool = False,
) -> Callable[[Handler[P]], Handler[P]]:
    if not job_type or len(job_type) > 64:
        raise ValueError("job type must be 1..64 characters")
    if max_attempts < 1:
        raise ValueError("max_attempts must be >= 1")

    def deco(fn: Handler[P]) -> Handler[P]:
        # Re-registration (module re-import) replaces the entry; last one wins.
        _REGISTRY[job_type] = HandlerSpec(
            job_type, fn, payload or RawPayload, max_attempts,  # type: ignore[arg-type]
            timeout_s, dict(resource_fields or {}), full_model, validate, internal)
        return fn

    return deco


def get_handler(job_type: str) -> HandlerSpec[Any]:
    try:
        return _REGISTRY[job_type]
    except KeyError:
        raise InvalidInput(
            f"unknown job type {job_type!r}; known: {sorted(_REGISTRY)}", field="type"
        ) from None


def job_types() -> list[str]:
    return sorted(_REGISTRY)


def load_handlers(extra: Iterable[str] = (), *, app: bool = True) -> list[str]:
    """Import the application's handlers (``cellsvc.jobs``) and ``extra`` modules.

    Only the absence of ``cellsvc.jobs`` itself is tolerated; an import error inside it
    (a missing dependency, a bug) propagates so that a broken deployment fails loudly.
    """
    if app:
        try:
            importlib.import_module(APP_HANDLERS_MODULE)
        except ModuleNotFoundError as exc:
            if exc.name != APP_HANDLERS_MODULE:
                raise
    for mod in extra:
        importlib.import_module(mod)
    return job_types()
