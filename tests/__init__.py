"""The tests; the folders mirror src/forklift_ftc (README.md, "Tests")."""
