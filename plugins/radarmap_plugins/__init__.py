"""radarmap's built-in plugins, written exactly as a third party writes them.

Each module listed in ``radarmap.plugin_manager.BUILTIN_PLUGINS`` is one plugin: a kind's
components (``noise_models``, ``detectors``, ...), or a subsystem with its components and
commands (``sources`` with the simulator's ``simulate``, ``navtech`` with ``emulate``,
``rosbag``, which needs the ``[ros]`` extra). They import only radarmap's public API.
"""
