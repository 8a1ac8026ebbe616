"""Pipeline stages: each reads its inputs from files and writes one output file atomically."""
