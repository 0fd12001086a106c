"""Opening buses — for entry points only; library code is always handed a bus.

The bus comes from python-can's own configuration (``can.Bus(config_context="maggie")``:
the ``[maggie]`` section of ``can.conf``, or ``CAN_INTERFACE`` / ``CAN_CHANNEL`` /
``CAN_BITRATE``), overridden by whatever the command line names. ``virtual``, ``slcan``
and ``socketcan`` are all one configuration away.
"""

from __future__ import annotations

import configparser
import contextlib
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import can

from maggie_hw.errors import ConfigError, HardwareUnavailable


def parse_bus_options(options: Sequence[str]) -> dict[str, Any]:
    """``KEY=VALUE`` pairs; values that read as numbers or booleans become them."""
    out: dict[str, Any] = {}
    for item in options:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"bus option {item!r}: expected KEY=VALUE")
        low = value.lower()
        if low in ("true", "false"):
            out[key] = low == "true"
        else:
            try:
                out[key] = int(value)
            except ValueError:
                try:
                    out[key] = float(value)
                except ValueError:
                    out[key] = value
    return out


CONTEXT = "maggie"


def python_can_configuration() -> tuple[dict[str, Any], str]:
    """(the bus python-can's configuration names, where it was found), or ({}, "") when
    no source names an interface — as ``can.Bus(config_context="maggie")`` would read it:
    ``can.rc``, ``CAN_INTERFACE_MAGGIE``/``CAN_INTERFACE`` (and ``CAN_CHANNEL``...), then the
    ``[maggie]`` or ``[default]`` section of ``can.conf``."""
    sources: list[tuple[str, dict[str, Any]]] = [("can.rc", dict(can.rc))]
    for suffix in (f"_{CONTEXT.upper()}", f"_{CONTEXT}", ""):
        env = {k: os.environ[f"CAN_{k.upper()}{suffix}"] for k in ("interface", "channel", "bitrate")
               if os.environ.get(f"CAN_{k.upper()}{suffix}")}
        sources.append((", ".join(f"CAN_{k.upper()}{suffix}" for k in env) or "environment", env))
    files = [str(Path(p).expanduser()) for p in can.util.CONFIG_FILES]
    for section in (CONTEXT, "default"):
        parser = configparser.ConfigParser()
        read = parser.read(files)
        if parser.has_section(section):
            sources.append((f"[{section}] of {', '.join(read)}", dict(parser.items(section))))
    for where, cfg in sources:
        if cfg.get("interface") or cfg.get("bustype"):
            resolved = can.util.load_config(context=CONTEXT)
            return {k: v for k, v in resolved.items() if v is not None}, where
    return {}, ""


def describe_bus(config: dict[str, Any]) -> str:
    return " ".join(f"{k}={config[k]}" for k in ("interface", "channel", "bitrate") if config.get(k))


def bus_named(options: dict[str, Any]) -> bool:
    """A bus is named: by these options (its interface), or by python-can's own configuration."""
    return bool(options.get("interface") or options.get("bustype") or python_can_configuration()[0])


def open_configured_bus(interface: str | None = None, channel: str | None = None,
                        bitrate: int | None = None, **options: Any) -> can.BusABC:
    if bitrate is not None and (isinstance(bitrate, bool) or not isinstance(bitrate, int) or bitrate <= 0):
        raise ConfigError(f"bitrate {bitrate!r}: expected a whole number of bit/s > 0, e.g. 500000")
    kwargs = dict(options)
    if interface:
        kwargs["interface"] = interface
    if channel:
        kwargs["channel"] = channel
    if bitrate:
        kwargs["bitrate"] = bitrate
    where = ", ".join(f"{k}={v}" for k, v in kwargs.items()) or "python-can's configuration"
    if not bus_named(kwargs):
        raise ConfigError("no CAN bus is configured: name one — -i/-c on the command line, or "
                          "python-can's own configuration (CAN_INTERFACE and CAN_CHANNEL, or the "
                          "[maggie] section of can.conf)")
    try:
        return can.Bus(config_context=CONTEXT, **kwargs)
    except (can.CanInterfaceNotImplementedError, ValueError, TypeError, ImportError) as exc:
        raise ConfigError(f"cannot open the CAN bus ({where}): {exc}") from None
    except (can.CanError, OSError) as exc:
        # the configuration is fine, the device is not there (yet): worth trying again
        raise HardwareUnavailable(f"cannot open the CAN bus ({where}): {exc}") from None


def shut_quietly(bus: can.BusABC) -> None:
    """Shut ``bus``, which may be shut already (a BusLink shuts the one it takes down) or broken:
    python-can's slcan writes to its port on a second shutdown and raises."""
    with contextlib.suppress(can.CanError, OSError, ValueError):
        bus.shutdown()
