"""Task environments, one folder each (env, config, success check, language, oracle).

`envs.registry.BUILTIN` lists them; a new task adds its folder and one row there.
"""
