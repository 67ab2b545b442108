"""An independent reading of the wire contract: docs/PROTOCOL.md's JSON-text rules, then
the JSON Schema files of protocol/schemas through the `jsonschema` package.

`schema_accepts(payload)` knows nothing of `protocol.messages`: it applies

1. the JSON-text rules of docs/PROTOCOL.md that no schema can state: at most 65,536
   bytes, UTF-8, strict RFC 8259 JSON (no NaN / Infinity tokens, no byte-order mark);
2. the schema of the payload's kind (payload.schema.json), with the two documented
   refinements JSON Schema leaves to the application: an "integer" is an integer literal
   (the JSON text ``3``; ``3.0`` is a number but not an integer), and the plan's
   ``x-strictlyIncreasing`` and ``x-sameLength`` keywords, implemented here from their
   definition in docs/PROTOCOL.md.
"""

from __future__ import annotations

import json

from jsonschema import Draft202012Validator, ValidationError, validators
from referencing import Registry, Resource
from referencing.jsonschema import DRAFT202012

from protocol.schemas import PAYLOAD_SCHEMA, load, load_all

__all__ = ["MAX_BYTES", "strict_validator", "schema_errors", "schema_accepts", "parse_text"]

MAX_BYTES = 65_536  # docs/PROTOCOL.md, "JSON text"


def _strictly_increasing(validator, value, instance, schema):
    if not value or not validator.is_type(instance, "array"):
        return
    for i, (a, b) in enumerate(zip(instance, instance[1:], strict=False)):
        if validator.is_type(a, "number") and validator.is_type(b, "number") and not b > a:
            yield ValidationError(f"item {i + 1} ({b!r}) is not greater than item {i} ({a!r})")


def _same_length(validator, value, instance, schema):
    if not validator.is_type(instance, "object"):
        return
    arrays = [instance[name] for name in value if name in instance]
    if all(validator.is_type(a, "array") for a in arrays) and len({len(a) for a in arrays}) > 1:
        yield ValidationError(f"{', '.join(value)} must have the same length")


def _integer_literal(checker, instance) -> bool:
    return isinstance(instance, int) and not isinstance(instance, bool)


_Strict = validators.extend(
    Draft202012Validator,
    validators={"x-strictlyIncreasing": _strictly_increasing, "x-sameLength": _same_length},
    type_checker=Draft202012Validator.TYPE_CHECKER.redefine("integer", _integer_literal),
)


def _unmarked(schema: dict) -> dict:
    # Without "$schema", a $ref into another file keeps this extended validator class;
    # with it, jsonschema would switch to the plain Draft 2020-12 class there.
    return {k: v for k, v in schema.items() if k != "$schema"}


def strict_validator(name: str = PAYLOAD_SCHEMA):
    """A validator of the schema file ``name``, the other files resolvable by ``$id``."""
    registry = Registry().with_resources(
        (uri, Resource(_unmarked(schema), specification=DRAFT202012))
        for uri, schema in load_all().items())
    return _Strict(_unmarked(load(name)), registry=registry)


_VALIDATOR = strict_validator()


class _Constant(ValueError):
    pass


def _reject(name: str):
    raise _Constant(name)


def parse_text(payload: bytes) -> tuple[object | None, str]:
    """(the JSON value, "") if ``payload`` obeys the JSON-text rules, else (None, why)."""
    if len(payload) > MAX_BYTES:
        return None, f"{len(payload)} bytes"
    try:
        text = payload.decode("utf-8")
    except UnicodeDecodeError:
        return None, "not UTF-8"
    try:
        return json.loads(text, parse_constant=_reject), ""
    except _Constant as exc:
        return None, f"token {exc}"
    except RecursionError:
        return None, "nested beyond the parser's limit"
    except ValueError as exc:
        return None, f"not JSON: {exc}"


def schema_errors(payload: bytes) -> list[str]:
    """Why the payload breaks the contract as the schema files state it ([] if it does not)."""
    value, why = parse_text(payload)
    if why:
        return [why]
    return [e.message for e in _VALIDATOR.iter_errors(value)]


def schema_accepts(payload: bytes) -> bool:
    return not schema_errors(payload)
