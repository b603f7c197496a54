"""What the vehicle flies: references and disturbances, scenario files and families, tool paths."""
