"""USD authoring of robots, payloads and team scenes, written with pxr from the facts."""
