//! cell-screw-vision: holes and newly inserted screws from camera images (Sobel, erosion, blobs, NCC)
