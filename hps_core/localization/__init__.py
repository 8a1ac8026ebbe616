"""Camera localization in the scanned scene: features, matching, retrieval, the database, the localizer."""
