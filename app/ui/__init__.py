"""The supervisor web app on viser: scene, corner editor, menu, heat map, session."""
