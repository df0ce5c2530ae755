"""The tests; the folders mirror src/forklift_ftc (docs/developing.md, "Tests")."""
