"""The shipped configs, installed as the package ``semantic.configs`` (see pyproject.toml):
default.yaml (every setting), worlds/*.yaml (the simulator's worlds), tune/space.yaml (the
search space of ``semfuse tune``). Read them with :mod:`semantic.resources`."""
