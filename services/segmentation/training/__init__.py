"""Training the segmentation network on rendered frames (``recompose train segmentation``)."""
