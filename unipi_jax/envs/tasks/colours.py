"""Ravens' colour table (Tableau palette) and CLIPort's seen/unseen colour sets."""
import numpy as np

COLOUR_NAMES = ("blue", "red", "green", "orange", "yellow", "purple", "pink", "cyan", "brown",
                "white", "gray")
COLOUR_RGB = np.array([
    [78, 121, 167], [255, 87, 89], [89, 169, 79], [242, 142, 43], [237, 201, 72],
    [176, 122, 161], [255, 157, 167], [118, 183, 178], [156, 117, 95], [255, 255, 255],
    [186, 176, 172]], np.float32) / 255.0
SEEN = tuple(COLOUR_NAMES.index(n) for n in ("blue", "red", "green", "yellow", "brown", "gray", "cyan"))
UNSEEN = tuple(COLOUR_NAMES.index(n) for n in ("blue", "red", "green", "orange", "purple", "pink", "white"))
