"""What a run leaves behind: the results database, its readers, the array cache and atomic writes."""
