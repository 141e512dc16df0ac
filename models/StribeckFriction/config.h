/* StribeckFriction has no state beyond its variables. */
#ifndef STRIBECKFRICTION_CONFIG_H
#define STRIBECKFRICTION_CONFIG_H
typedef struct { int unused; } ModelState;
#endif
