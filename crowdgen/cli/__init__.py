"""Command-line interface: ``crowdgen <group> <command>``.

Each stage package contributes its commands through a ``register(subparsers)``
function in its own ``cli`` module; this package only assembles them and turns
:class:`crowdgen.errors.CrowdgenError` into a message and exit code 2.
"""
