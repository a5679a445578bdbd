"""The `dldrl` command line: `main.main` and one module per subcommand."""
