objects:
  - {kind: chair, name: chair, position: [1.2, 2.0], yaw: 180}
  - {kind: table, name: table, position: [-1.2, 3.5]}
