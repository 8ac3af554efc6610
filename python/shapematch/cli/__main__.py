"""``python -m shapematch.cli``: the ``shapematch`` command line, as ``python -m shapematch``."""

# Guarded: mypy.stubtest imports every module, and the CLI exits when run.
if __name__ == "__main__":
    from shapematch.cli import main

    main()
