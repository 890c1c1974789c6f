"""The segmentation expert: instance masks, a category distribution and a score per instance from RGB-D."""
