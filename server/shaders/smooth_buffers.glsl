// The normals a smoothing pass reads and the normals it writes (server/smoothing.py binds
// them): one vec4 per pixel at row * u_size.x + col, row 0 at the top.
layout(std430, binding = NORMAL_BINDING) readonly buffer Normals {
    vec4 normals[];  // xyz = normal, w = object id
};
layout(std430, binding = SMOOTHED_BINDING) writeonly buffer Smoothed {
    vec4 smoothed[];
};

uniform ivec2 u_size;
