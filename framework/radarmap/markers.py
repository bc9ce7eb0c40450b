"""The pluggy markers. ``PROJECT_NAME`` is also the entry-point group and the hook prefix."""

from __future__ import annotations

import pluggy

PROJECT_NAME = "radarmap"

hookspec = pluggy.HookspecMarker(PROJECT_NAME)
hookimpl = pluggy.HookimplMarker(PROJECT_NAME)
