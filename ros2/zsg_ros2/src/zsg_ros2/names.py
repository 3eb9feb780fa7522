"""ROS 2's command line and names without ROS 2: `--ros-args` with `-r from:=to` remaps
(`__node` and `__ns` included) and `-p name:=value` parameters, and names resolved as rcl
resolves them (`~/x` under the node, `x` under its namespace, `/x` as it is), then put on the
DDS wire as ROS 2 does (`rt/` before a topic, `rq/…Request` and `rr/…Reply` for a service)."""

from __future__ import annotations

from dataclasses import dataclass, field


class ArgumentError(ValueError):
    """A `--ros-args` argument that cannot be read; the message says the form it takes."""


@dataclass
class RosArgs:
    """What `--ros-args` said: the node's name and namespace, remap rules, parameters."""

    node: str
    namespace: str = "/"
    remaps: list[tuple[str, str]] = field(default_factory=list)
    params: dict[str, object] = field(default_factory=dict)


def value(text: str) -> object:
    """A parameter value as ROS 2 reads one from the command line (YAML scalars)."""
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text.strip("'\"")


def parse(argv: list[str], node: str) -> RosArgs:
    """The ROS arguments among `argv` (those after `--ros-args`, up to `--`)."""
    args = RosArgs(node)
    inside, i = False, 0
    while i < len(argv):
        a = argv[i]
        if a == "--ros-args":
            inside = True
        elif a == "--":
            inside = False
        elif inside and a in ("-r", "--remap", "-p", "--param"):
            if i + 1 >= len(argv) or ":=" not in argv[i + 1]:
                raise ArgumentError(f"{a} takes NAME:=VALUE, as in {a} image:=/camera/color/image_raw")
            key, val = argv[i + 1].split(":=", 1)
            if a in ("-p", "--param"):
                args.params[key] = value(val)
            elif key == "__node" or key == "__name":
                args.node = val
            elif key == "__ns":
                args.namespace = val if val.startswith("/") else "/" + val
            else:
                args.remaps.append((key, val))
            i += 1
        elif inside:
            raise ArgumentError(f"unknown ROS argument {a!r}: this node takes -r FROM:=TO and -p NAME:=VALUE")
        i += 1
    return args


def resolve(name: str, namespace: str, node: str) -> str:
    """The fully qualified name: `~/x` → `/ns/node/x`, `x` → `/ns/x`, `/x` → `/x`."""
    ns = namespace.rstrip("/")
    if name.startswith("~"):
        return f"{ns}/{node}{name[1:]}"
    return name if name.startswith("/") else f"{ns}/{name}"


def remapped(name: str, args: RosArgs) -> str:
    """`name` resolved, after the first remap rule whose left side resolves to the same name."""
    fqn = resolve(name, args.namespace, args.node)
    for src, dst in args.remaps:
        if resolve(src, args.namespace, args.node) == fqn:
            return resolve(dst, args.namespace, args.node)
    return fqn


def topic(fqn: str) -> str:
    """A topic's DDS name."""
    return "rt" + fqn


def service_topics(fqn: str) -> tuple[str, str]:
    """A service's request and reply topics on DDS."""
    return f"rq{fqn}Request", f"rr{fqn}Reply"
