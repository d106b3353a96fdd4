"""crowdgen studio: the interactive editor in the browser (``crowdgen studio RECIPE``; docs/studio.md).

Public surface::

    from crowdgen.studio.project import Project      # a recipe's characters, their edits, save
    from crowdgen.studio.server import create_app    # the Starlette app serving a Project
    app = create_app(Project("recipes/office.toml"))

The top layer beside ``crowdgen.cli``: it imports the stages below and nothing imports it but the CLI.
This module imports nothing, so that ``crowdgen --help`` does not load the web stack.
"""
