"""MPEG-4 facial animation parameters: estimation, filtering, files and ARKit mapping."""
