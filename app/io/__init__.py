"""What a job leaves behind: the report folder (report.json, dose maps, picture, cells) and its image."""
