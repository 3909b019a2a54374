"""Reading a built corpus: layout (finished builds and their files), query, verify, stats."""
