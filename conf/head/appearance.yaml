# @package model
# The paper's CDR head: the crop's backbone features alone (docs/method.md §23 for the box
# inputs the other heads take). head=appearance | geometry | both
box_inputs: false
image_features: true
