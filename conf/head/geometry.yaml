# @package model
# The head on the box inputs alone: log w, log h, centre column, bottom row, edge flag and the
# class (docs/method.md §23); no crop is read and the backbone is not run. Not in the paper.
box_inputs: true
image_features: false
