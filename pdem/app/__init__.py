"""The command line: errors and exit codes, the parser and one module per command."""
