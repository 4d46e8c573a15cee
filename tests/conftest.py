"""Test session set-up.

The persistent cache is off for the tests (``RIGRAPH_CACHE=off``, inherited by the commands
they start), so that compute counts never depend on which test ran first; the tests of the
persistent cache give their own folders.
"""
import os

os.environ["RIGRAPH_CACHE"] = "off"
