"""Readers and writers of character files: glTF, USD (UsdSkel) and OBJ."""

import os as _os

# USD's binary (crate) reader maps each file into memory, and a file saved in place (truncated,
# then written) while mapped kills the process with SIGBUS; with pread a short read is a read
# error instead (USD's own switch, a few percent slower by its authors' measure). Set before any
# crate file is read; a value set by the user wins.
_os.environ.setdefault("USDC_USE_PREAD", "1")
