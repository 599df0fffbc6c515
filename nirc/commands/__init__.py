"""Front-door orchestration behind the CLI (eval, bench, reproduce): with ``nirc/cli.py`` the only
code that sees every package. Nothing below the front door imports from here."""
