"""The inspector's CLI plugin (commands: view, video, thresholds, interactive)."""
