# Living room, 6 x 5 x 2.6 m: a sofa corner facing the TV, a dining table, shelves.
name: living_room
seed: 23
room: {size: [6.0, 5.0, 2.6], floor_material: wood}
free_area: {center: [3.0, 2.5], radii: [1.0, 0.7], height: [0.9, 1.7]}
objects:
  - {class: sofa, position: [3.0, 4.5, 0.0], yaw: 0}
  - {class: armchair, position: [0.9, 3.9, 0.0], yaw: 60}
  - {class: armchair, position: [5.1, 3.9, 0.0], yaw: -60}
  - {class: table, position: [3.0, 3.5, 0.0], size: [1.0, 0.6, 0.45]}
  - {class: tv, position: [3.0, 0.1, 0.7]}
  - {class: cabinet, position: [3.0, 0.25, 0.0], size: [1.6, 0.45, 0.6]}
  - {class: bookshelf, position: [0.2, 1.2, 0.0], yaw: 90}
  - {class: bookshelf, position: [0.2, 2.2, 0.0], yaw: 90, size: [0.9, 0.35, 1.4]}
  - {class: plant, position: [0.4, 0.4, 0.0]}
  - {class: plant, position: [5.6, 0.4, 0.0], size: [0.5, 0.5, 1.4]}
  - {class: plant, position: [5.6, 4.6, 0.0], size: [0.35, 0.35, 0.8]}
  - {class: lamp, position: [0.4, 4.6, 0.0]}
  - {class: lamp, position: [4.3, 4.7, 0.0], size: [0.3, 0.3, 1.4]}
  - {class: table, position: [5.2, 2.0, 0.0], yaw: 90}
  - {class: chair, position: [4.55, 1.6, 0.0], yaw: -90}
  - {class: chair, position: [4.55, 2.4, 0.0], yaw: -90}
  - {class: chair, position: [5.85, 2.0, 0.0], yaw: 90, size: [0.45, 0.45, 0.9]}
  - {class: box, position: [1.8, 0.3, 0.0], yaw: 15}
  - {class: bin, position: [4.2, 0.3, 0.0]}
  - {class: monitor, position: [5.2, 2.0, 0.75], yaw: 90}
  - {class: box, position: [0.25, 3.0, 0.0], yaw: 80, size: [0.45, 0.35, 0.35]}
