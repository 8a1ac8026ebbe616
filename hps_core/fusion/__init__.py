"""The fit's parts: filtering the localization, aligning the suit to the scene, the energy terms."""
