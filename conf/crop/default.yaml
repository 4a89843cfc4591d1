# Crops (docs/method.md §8): frames resized to 1242x375 / rfactor (621x187),
# square windows of side 2*ceil(cfactor*187/2) (58 px at 0.3) around the box centre.
cfactor: ${cfactor}
rfactor: 2.0
# bicubic_aa: bicubic with antialiasing (PIL's resize default, the authors' filter); or bilinear_aa
filter: bicubic_aa
# The protocol's switches of the crop (padding, box normalisation, centre arithmetic) come
# from protocol= (cdr.method.protocol.ProtocolSpec.crop).
