"""Commands that chain stages: the whole pipeline, the demo, the benchmark."""
