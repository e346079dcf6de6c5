# Office, 8 x 6 x 3 m: three desk workplaces, storage on the north wall, a meeting corner
# and a lounge corner. Positions are the bottom centres of the objects' bounding boxes (m),
# yaw in degrees about world z; the origin is the south-west floor corner.
name: office
seed: 11
room: {size: [8.0, 6.0, 3.0]}
free_area: {center: [4.0, 3.0], radii: [1.5, 0.9], height: [0.9, 1.8]}
objects:
  # south wall: workplaces
  - {class: desk, position: [1.5, 0.4, 0.0], yaw: 180}
  - {class: desk, position: [4.0, 0.4, 0.0], yaw: 180}
  - {class: desk, position: [6.5, 0.4, 0.0], yaw: 180}
  - {class: monitor, position: [1.5, 0.35, 0.75], yaw: 180}
  - {class: monitor, position: [4.0, 0.35, 0.75], yaw: 180}
  - {class: monitor, position: [6.5, 0.35, 0.75], yaw: 180, size: [0.65, 0.2, 0.5]}
  - {class: chair, position: [1.5, 1.15, 0.0], yaw: 0}
  - {class: chair, position: [4.0, 1.15, 0.0], yaw: 15}
  - {class: chair, position: [6.5, 1.15, 0.0], yaw: -10}
  - {class: bin, position: [2.45, 0.3, 0.0]}
  - {class: bin, position: [4.95, 0.3, 0.0]}
  - {class: bin, position: [5.55, 0.3, 0.0], size: [0.25, 0.25, 0.35]}
  - {class: printer, position: [3.2, 0.3, 0.0], yaw: 180}
  # north wall: storage and a whiteboard
  - {class: bookshelf, position: [1.0, 5.78, 0.0]}
  - {class: bookshelf, position: [2.2, 5.78, 0.0], size: [0.9, 0.35, 1.6]}
  - {class: whiteboard, position: [3.7, 5.97, 0.9]}
  - {class: cabinet, position: [5.2, 5.7, 0.0]}
  - {class: cabinet, position: [6.3, 5.7, 0.0], size: [0.8, 0.45, 0.9]}
  - {class: box, position: [6.3, 5.7, 0.9], yaw: 10}
  - {class: plant, position: [7.5, 5.6, 0.0]}
  # west wall: meeting corner
  - {class: table, position: [0.7, 3.0, 0.0], yaw: 90}
  - {class: chair, position: [1.45, 2.6, 0.0], yaw: 90}
  - {class: chair, position: [1.45, 3.4, 0.0], yaw: 80}
  - {class: lamp, position: [0.3, 4.7, 0.0]}
  - {class: plant, position: [0.35, 0.35, 0.0], size: [0.4, 0.4, 0.9]}
  # east wall: lounge corner
  - {class: sofa, position: [7.5, 3.0, 0.0], yaw: -90}
  - {class: plant, position: [7.6, 0.4, 0.0], size: [0.5, 0.5, 1.3]}
  - {class: lamp, position: [7.65, 1.6, 0.0]}
  - {class: box, position: [7.45, 4.75, 0.0], yaw: 5}
  - {class: box, position: [6.85, 4.9, 0.0], yaw: -20, size: [0.5, 0.4, 0.4]}
  - {class: bin, position: [5.9, 4.6, 0.0]}
  - {class: armchair, position: [2.0, 4.7, 0.0], yaw: 200}
