"""The vehicle's structure and its files: model TOML, URDF import, MJCF export, inertia, rotors."""
