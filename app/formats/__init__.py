"""File formats read at the edges, below the job layer: lamp files (CSV profiles, IES photometry)."""
