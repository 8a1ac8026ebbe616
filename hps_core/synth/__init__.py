"""The synthetic-capture generator (``hps synth``): scenes, motion, sensors and ground truth."""
