"""The Foxglove layout shipped with the package (docs/foxglove-layout.json links to it), and
the line a live view prints so that a viewer knows what to open."""

from __future__ import annotations

from importlib import resources

LAYOUT_RESOURCE = "foxglove-layout.json"


def layout_path() -> str:
    """Where the layout file is, in this install (a source tree or site-packages)."""
    return str(resources.files("swarm.trace") / LAYOUT_RESOURCE)


def live_line(url: str, lockstep: bool, speed: float | None) -> str:
    """``live view: ws://...``, with what to import in Foxglove and how the run is paced."""
    if not lockstep:
        pace = "realtime"
    elif speed is None:
        pace = "lockstep runs as fast as it can: --speed 1 paces it to the wall clock"
    else:
        pace = f"lockstep paced to {speed:g}x the wall clock (--speed)"
    return (
        f"live view: {url} (Foxglove: Open connection, then Layouts > Import from file: "
        f"{layout_path()}); {pace}"
    )
