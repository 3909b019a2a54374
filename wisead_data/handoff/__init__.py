"""Hand-off stage (DESIGN section 5): MobileVLM export, Hub publishing, a torch Dataset.

Nothing here yet."""
