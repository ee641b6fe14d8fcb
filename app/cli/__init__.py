"""The command line: the entry point (``main``), one module per subcommand in ``commands/``,
and the option types the commands share. A command parses, calls one function of ``app`` or
``analysis``, and renders its result; the work itself lives there, callable from scripts."""
