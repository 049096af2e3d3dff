"""End-to-end pipelines, one module per paper reproduction.

A pipeline module that the ``radiomap reproduce NAME`` command can run defines ``CLI_NAME`` (str),
``CLI_HELP`` (str), ``add_arguments(parser)`` and ``run_cli(args) -> int``.
"""
