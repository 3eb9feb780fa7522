"""ROS 2 message types on the DDS wire, made from their `.msg` / `.srv` definitions (in
`interfaces/`, as ROS 2 ships them less their comments): each becomes a Cyclone DDS struct named
as ROS 2 names it on the wire (`sensor_msgs::msg::dds_::Image_`), so samples are CDR exactly as
a ROS 2 node's; and each has its full definition text (dependencies appended, as `ros2 bag`
and MCAP store it) for recording."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cyclonedds.idl import IdlStruct, _builder, make_idl_struct
from cyclonedds.idl import types as t
from cyclonedds.idl._machinery import BytesMachine

INTERFACES = Path(__file__).parent / "interfaces"

# `uint8[]` (an image's pixels, a cloud's points) read and written as `bytes`: the same CDR (a
# length, then the octets) and the same type to discovery, without a Python list of a million
# ints per image (Cyclone's Python binding reads `sequence[uint8]` element by element, ~100 ms
# for one 640×480 frame; this takes ~1 ms). tests/python/test_ros2.py checks the bytes are
# those of the element-by-element encoding.
_builder.Builder.easy_types[t.sequence(t.uint8)] = BytesMachine

# ROS 2 primitive types and their DDS types.
_PRIMITIVES: dict[str, Any] = {
    "bool": bool, "byte": t.uint8, "char": t.uint8, "float32": t.float32, "float64": t.float64,
    "int8": t.int8, "uint8": t.uint8, "int16": t.int16, "uint16": t.uint16, "int32": t.int32,
    "uint32": t.uint32, "int64": t.int64, "uint64": t.uint64, "string": str,
}  # fmt: skip
_ZERO: dict[str, Any] = {"bool": False, "string": ""}
SEPARATOR = "=" * 80


@dataclass(frozen=True)
class Field:
    """One field of a definition: its base type (`float64`, `std_msgs/Header`), whether it is a
    sequence (`array` None) or an array of `array` elements, and its default."""

    name: str
    base: str
    is_list: bool
    array: int | None
    default: Any


def _qualify(base: str, package: str) -> str:
    base = base.split("<=")[0]  # bounded strings read as strings
    if base in _PRIMITIVES:
        return base
    if base == "Header":
        return "std_msgs/Header"
    return base if "/" in base else f"{package}/{base}"


def parse(text: str, package: str) -> list[Field]:
    """The fields of a `.msg` body (constants and comments skipped)."""
    fields = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        kind, rest = line.split(None, 1)
        if "=" in rest:  # a constant
            continue
        name, *default = rest.split(None, 1)
        is_list, array = kind.endswith("]"), None
        if is_list:
            kind, size = kind[:-1].split("[")
            array = int(size) if size and not size.startswith("<=") else None
        base = _qualify(kind, package)
        value = float(default[0]) if default and base.startswith("float") else None
        fields.append(Field(name, base, is_list, array, value))
    return fields


def _source(name: str) -> tuple[str, str, str]:
    """(package, kind, text) of `pkg/Type` (a message) or `pkg/srv/Type` (a service)."""
    parts = name.split("/")
    package, kind, type_name = (parts[0], "msg", parts[1]) if len(parts) == 2 else parts
    path = INTERFACES / package / kind / f"{type_name}.{kind}"
    return package, kind, path.read_text()


def _dds_name(package: str, kind: str, type_name: str) -> str:
    return f"{package}::{kind}::dds_::{type_name}_"


@functools.cache
def message(name: str) -> type[IdlStruct]:
    """The DDS type of a message, `sensor_msgs/Image`."""
    package, _, text = _source(name)
    return _struct(package, "msg", name.split("/")[-1], parse(text, package))


@functools.cache
def service(name: str) -> tuple[type[IdlStruct], type[IdlStruct]]:
    """The request and response types of a service, `zsg_interfaces/srv/Ground`, as
    rmw_cyclonedds_cpp puts them on the wire: each led by the request's identity (the client's
    writer GUID, folded to 64 bits, and its sequence number) that the reply echoes."""
    package, _, text = _source(name)
    request, response = text.split("\n---\n")
    type_name = name.split("/")[-1]
    identity = [Field("client_guid", "uint64", False, None, None), Field("sequence_number", "int64", False, None, None)]
    return (
        _struct(package, "srv", f"{type_name}_Request", identity + parse(request, package)),
        _struct(package, "srv", f"{type_name}_Response", identity + parse(response, package)),
    )


def _struct(package: str, kind: str, type_name: str, fields: list[Field]) -> type[IdlStruct]:
    types = {f.name: _field_type(f) for f in fields}
    cls = make_idl_struct(f"{type_name}_", _dds_name(package, kind, type_name), types)
    cls.__zsg_fields__ = fields  # type: ignore[attr-defined]
    return cls


def _field_type(f: Field) -> Any:
    element = _PRIMITIVES[f.base] if f.base in _PRIMITIVES else message(f.base)
    if not f.is_list:
        return element
    return t.array[element, f.array] if f.array is not None else t.sequence[element]


def new(cls: type[IdlStruct], **values: Any) -> Any:
    """A sample of `cls` with `values` set and every other field its ROS 2 default (zeros, empty
    strings and sequences, nested defaults, a quaternion's w = 1)."""
    fields: list[Field] = cls.__zsg_fields__  # type: ignore[attr-defined]
    return cls(**{f.name: values[f.name] if f.name in values else _default(f) for f in fields})


def _default(f: Field) -> Any:
    octets = f.base in ("uint8", "byte")
    if f.is_list and f.array is None:
        return b"" if octets else []
    if f.is_list and octets:
        return bytes(f.array or 0)  # a fixed octet array is read and written as bytes

    def one() -> Any:
        if f.base not in _PRIMITIVES:
            return new(message(f.base))
        if f.default is not None:
            return f.default
        return _ZERO.get(f.base, 0.0 if f.base.startswith("float") else 0)

    return [one() for _ in range(f.array or 0)] if f.is_list else one()


@functools.cache
def definition(name: str) -> str:
    """The full definition of a message as ROS 2 records it (`ros2msg` in MCAP): its own text,
    then each message it uses, once, after a line of `=` and `MSG: pkg/Type`."""
    order: list[str] = []

    def visit(n: str) -> None:
        package, _, text = _source(n)
        for f in parse(text, package):
            if f.base not in _PRIMITIVES and f.base not in order:
                order.append(f.base)
                visit(f.base)

    visit(name)
    parts = [_source(name)[2].rstrip("\n")]
    parts += [f"{SEPARATOR}\nMSG: {dep}\n{_source(dep)[2].rstrip()}" for dep in order]
    return "\n".join(parts) + "\n"


__all__ = ["Field", "definition", "message", "new", "parse", "service"]
