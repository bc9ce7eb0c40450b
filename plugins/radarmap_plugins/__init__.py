"""radarmap's built-in plugins, written exactly as a third party writes them.

Each subpackage is one plugin module holding the registration hook of one component kind;
they are listed in ``radarmap.plugin_manager.BUILTIN_PLUGINS``.
"""
