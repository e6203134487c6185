"""Models (built by later issues; see README's roadmap)."""
