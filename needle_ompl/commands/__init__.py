"""Command modules: each defines NAME, HELP, add_arguments(parser) and run(args) -> exit code."""
