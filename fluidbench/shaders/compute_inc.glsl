// Shared by every compute kernel: one invocation per element, the work groups laid out in x
// first and then y, because a dispatch may have only 65535 groups along x (GLES 3.1 minimum).
layout(local_size_x = LOCAL_SIZE) in;

int invocation() {
    return int(gl_GlobalInvocationID.x + gl_GlobalInvocationID.y * gl_NumWorkGroups.x
               * uint(LOCAL_SIZE));
}
