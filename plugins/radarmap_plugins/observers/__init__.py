"""Built-in observers. Each is a plugin module of its own (so that one can be blocked alone):
:mod:`.progress`, the terminal progress display; :mod:`.rerun`, the live view in the Rerun viewer
(optional: ``pip install 'radarmap[view]'``)."""
