"""The suit's motion: recording sources, retargeting onto the body, resampling, contacts."""
