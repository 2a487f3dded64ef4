"""Reading the user's files (JSON, camera files) and writing outputs safely."""
