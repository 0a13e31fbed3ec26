"""The conventional layer (issue 18): frames the model cannot draw (no face, a new scene, a face it
fits badly or another person's) coded by a real low-delay video codec and carried as layer items."""
