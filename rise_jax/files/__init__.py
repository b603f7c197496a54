"""Files in and out: TOML inputs read with one-line errors, outputs written atomically, run folders."""
