"""What a run leaves: the per-step record streamed in chunks, run.mcap, the run folder,
the summary's metrics, the figures, and what a live watcher is told."""
