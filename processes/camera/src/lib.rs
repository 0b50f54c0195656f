//! cell-camera: camera/image from the sim renderer or an OpenCV device or file
