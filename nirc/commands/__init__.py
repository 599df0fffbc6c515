"""The front door's command bodies, one module per command (``nirc/cli.py`` parses and dispatches
here): with ``nirc/cli.py`` the only code that sees every package. Nothing below the front door
imports from here."""
