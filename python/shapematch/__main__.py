"""``python -m shapematch``: the ``shapematch`` command line."""

# Guarded: mypy.stubtest imports every module, and the CLI exits when run.
if __name__ == "__main__":
    from shapematch.cli import main

    main()
