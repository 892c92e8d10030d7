"""The fleet audit: many recordings through the verifier, their frames, episodes and report."""
