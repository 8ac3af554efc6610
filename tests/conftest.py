"""Test configuration: under CI, hypothesis draws the same examples every run, so that a
submission's result does not depend on luck; local runs keep exploring new examples."""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
