"""The phantom's tissue labels (``truth.npz: labels``), shared by the anatomy, the CT image
and the route check."""

OUTSIDE, CAVITY, SOFT, BONE, POLYP = 0, 1, 2, 3, 4
LABEL_NAMES = {OUTSIDE: "outside", CAVITY: "cavity", SOFT: "soft_tissue", BONE: "bone",
               POLYP: "polyp"}
