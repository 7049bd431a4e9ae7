"""The ``teleop`` command: :mod:`teleop.cli.main` dispatches to one module per subcommand."""
