"""Built-in observers: the terminal progress display."""

from .progress import radarmap_run_finished, radarmap_run_started, radarmap_scan_done

__all__ = ["radarmap_run_started", "radarmap_scan_done", "radarmap_run_finished"]
