"""One module per subcommand, each with ``register(commands)``; listed in ``app.cli.main``."""
