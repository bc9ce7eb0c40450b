"""Built-in observers. Each is a plugin module of its own (so that one can be blocked alone):
:mod:`.progress`, the terminal progress display."""
