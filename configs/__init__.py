"""The packaged pipeline configurations (installed as radarmap.configs)."""
