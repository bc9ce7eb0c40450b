"""Plain numpy and brute-force references the tests compare the production kernels against.

Nothing in ``radarmap`` or ``radarmap_plugins`` imports these. The tests import them as
``from reference.cfar import ...``: pytest (its default ``prepend`` import mode) puts
``tests/`` on ``sys.path`` for ``tests/conftest.py`` and for every test module there, as it
does for ``from helpers import ...``.
"""
