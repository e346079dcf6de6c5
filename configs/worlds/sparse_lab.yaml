# Sparse lab, 10 x 8 x 3 m: a few objects along the walls, spaced about 2 m apart, an empty
# middle where the drone flies. About two objects are in view at a time: the world that tests
# localization with fewer than the three objects a full-pose fix needs.
name: sparse_lab
seed: 41
room: {size: [10.0, 8.0, 3.0], floor_material: concrete}
free_area: {center: [5.0, 4.0], radii: [2.2, 1.6], height: [1.2, 1.8]}
objects:
  - {class: cabinet, position: [1.2, 0.3, 0.0], size: [1.0, 0.45, 0.9]}
  - {class: printer, position: [3.4, 0.35, 0.0]}
  - {class: whiteboard, position: [5.5, 0.05, 0.9]}
  - {class: plant, position: [7.6, 0.4, 0.0]}
  - {class: bookshelf, position: [9.75, 1.6, 0.0], yaw: 90}
  - {class: desk, position: [9.5, 4.0, 0.0], yaw: 90}
  - {class: monitor, position: [9.6, 4.0, 0.75], yaw: -90}
  - {class: bin, position: [9.6, 6.6, 0.0]}
  - {class: cabinet, position: [8.0, 7.7, 0.0], yaw: 180}
  - {class: box, position: [5.8, 7.6, 0.0], yaw: 10}
  - {class: sofa, position: [3.2, 7.5, 0.0], yaw: 180}
  - {class: lamp, position: [1.0, 7.4, 0.0]}
  - {class: bookshelf, position: [0.25, 5.0, 0.0], yaw: -90}
  - {class: chair, position: [0.7, 2.8, 0.0], yaw: 90}
