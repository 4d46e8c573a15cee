"""Readers and writers of character files: glTF, USD (UsdSkel) and OBJ."""
