# @package model
# The head on the crop's backbone features and the box inputs, joined before the regression
# block (docs/method.md §23). Not in the paper.
box_inputs: true
image_features: true
