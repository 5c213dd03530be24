"""The `spinefuse` command line: a thin Typer front end over the library."""
