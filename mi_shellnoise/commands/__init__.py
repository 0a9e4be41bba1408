"""The applications: the ``shellnoise`` command (``cli``) and one module per subcommand, each
with ``configure(parser)`` and ``run(args)``."""
